"""Named pause points, for tests that interrupt a command at a known place.

With the environment variable ``MAVQUAD_PAUSE_AT`` set to a point's name, the program
says ``mavquad: paused at NAME`` on stderr when it reaches that point and waits there (up
to a minute) for a signal, so that a test can send Ctrl-C exactly there instead of after
a guessed delay, on a fast machine and a slow one alike. Without it (always, in use) a
point costs one dictionary look-up. The points: ``run-start`` (``mavquad run`` before
its own Ctrl-C handler is set), ``step`` (the first step flight), ``bench`` (the first
bench phase), ``plot`` (drawing, the temporary image already created).
"""

from __future__ import annotations

import os
import sys
import time

ENV = "MAVQUAD_PAUSE_AT"
WAIT_S = 60.0
"""How long a point waits for the signal [s]."""


def pause_point(name: str) -> None:
    """Pause at ``name`` if ``MAVQUAD_PAUSE_AT`` asks for it (module docstring)."""
    if os.environ.get(ENV) != name:
        return
    print(f"mavquad: paused at {name}", file=sys.stderr, flush=True)
    time.sleep(WAIT_S)
