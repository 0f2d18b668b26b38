"""Rate-limited reporting: at most one line (or STATUSTEXT) per key per interval, with a
count of what was held back, so that a flood of bad input cannot flood the terminal or
the ground station."""

from __future__ import annotations

import time
from collections.abc import Callable


class Throttle:
    """Say ``text`` for ``key`` at most once per ``interval_s`` of wall-clock time.

    ``say(text)`` receives the text with " (and N more since the last report)" appended
    when reports were held back (unless ``suffix`` is False: STATUSTEXT has 50 bytes).
    Keys are kept up to ``max_keys`` (the oldest is dropped), so arbitrary input cannot
    grow memory."""

    __slots__ = ("_say", "interval_s", "max_keys", "_last", "_held", "clock", "suffix")

    def __init__(self, say: Callable[[str], None], interval_s: float,
                 max_keys: int = 256, clock: Callable[[], float] = time.monotonic,
                 suffix: bool = True) -> None:
        self._say = say
        self.suffix = suffix
        self.interval_s = float(interval_s)
        self.max_keys = int(max_keys)
        self.clock = clock
        self._last: dict[object, float] = {}
        self._held: dict[object, int] = {}

    def __call__(self, key: object, text: str) -> bool:
        """Report ``text`` now unless ``key`` was reported within the interval; True if
        it was said."""
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._held[key] = self._held.get(key, 0) + 1
            return False
        if last is None and len(self._last) >= self.max_keys:
            oldest = next(iter(self._last))
            del self._last[oldest]
            self._held.pop(oldest, None)
        self._last.pop(key, None)
        self._last[key] = now
        more = self._held.pop(key, 0)
        if more and self.suffix:
            text += f" (and {more} more since the last report)"
        self._say(text)
        return True
