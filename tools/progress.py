"""Progress bars for the long commands (``run --speedup max --duration``, ``step``,
``bench``): tqdm on stderr, and only when stderr is a terminal, so stdout stays clean JSON
or tables and logs or pipes never fill with bar redraws."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm

# no monitor thread: our bars are updated often enough, and a thread that wakes every 10 s
# would take the GIL from a real-time run (bench's pacing phase)
tqdm.monitor_interval = 0


def progress_bar(total: float, desc: str = "", unit: str = "it", *, quiet: bool = False,
                 **kw: Any) -> tqdm:
    """A tqdm bar on stderr; disabled (every call a no-op) when stderr is not a terminal
    or ``quiet`` is set. ``total`` is in ``unit`` (simulated seconds, runs, phases)."""
    disable = quiet or not _isatty(sys.stderr)
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=disable,
                leave=False, dynamic_ncols=True, **kw)


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or replaced stream
        return False
