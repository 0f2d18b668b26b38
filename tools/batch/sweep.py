"""The sweep's "batch" engine (``mavquad.sweep.RUNNERS``): a chunk of vehicles of one
combination through the batch kernel in one launch, with the same rows as the plain
engine (``mavquad.sweep.run_chunk_plain``), in vehicle order."""

from __future__ import annotations

from typing import Any

from mavquad.batch.engine import Flight, run_flights


def run_chunk_batch(spec: Any, chunk: Any) -> list[dict[str, Any]]:
    """Rows of ``chunk`` (a ``mavquad.sweep.Chunk`` of ``spec``): each vehicle what
    ``mavquad.sweep.fly`` would fly, flown by :func:`mavquad.batch.engine.run_flights`
    (flights the kernel cannot fly, e.g. noisy sensing or a plug-in controller, go
    through ``run_scenario`` one by one, as the plain engine does)."""
    from mavquad.sim_plant.vehicle import load_vehicle
    from mavquad.sweep import draw_vehicle, flight_args, result_row

    combo = spec.combos()[chunk.combo]
    nominal = load_vehicle()
    draws = [draw_vehicle(spec, i) for i in range(chunk.start, chunk.stop)]
    flights = []
    for d in draws:
        a = flight_args(spec, combo, d, nominal)
        flights.append(Flight(a["controller"], a["gains"], a["scenario"], a["seed"],
                              a["overrides"], a["vehicle"], a["controller_vehicle"],
                              a["environment"], a["initial_euler_rad"], a["sensors"]))
    results = run_flights(flights, duration_s=spec.duration_s, settle_s=spec.settle_s,
                          chunk_size=max(1, len(flights)))
    return [result_row(spec, combo, d, r) for d, r in zip(draws, results, strict=True)]
