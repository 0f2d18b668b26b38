"""The vectorised batch engine: many vehicles through the step scenarios at once, without
MAVLink (``engine.run_flights``), its sweep runner (``sweep.run_chunk_batch``) and its
compiled kernel (``kernel``, loaded by ``compiled``)."""

LAST_LAUNCH: dict[str, int] = {}
"""Vehicles and ticks of the last kernel launch (for the bench's counts)."""
