"""The vectorised batch engine: many vehicles through the step scenarios at once, without
MAVLink (``engine.run_flights``), its sweep runner (``sweep.run_chunk_batch``) and its
compiled kernel (``kernel``, loaded by ``compiled``)."""

LAST_LAUNCH: dict[str, float] = {}
"""Vehicles, ticks and wall seconds of the last kernel launch (the bench's counts)."""
KERNEL_S: list[float] = [0.0]
"""Wall seconds spent in kernel launches so far in this process."""
