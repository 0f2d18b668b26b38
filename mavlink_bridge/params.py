"""The parameter protocol over every parameter of the flight core's ParamStore.

- PARAM_REQUEST_LIST: every parameter as PARAM_VALUE with ``param_index`` 0..count−1 in
  declaration order and ``param_count`` = count, to the requester, paced at
  ``PARAMS_PER_PUMP`` per tick (a list of ~100 goes out within a few ticks, well under
  0.5 s of wall time in real time).
- PARAM_REQUEST_READ: by index (``param_index`` ≥ 0) or by name (−1); unknown ones are
  not answered and not announced (as ArduPilot; clients probe names), only logged.
- PARAM_SET: validated by ``ParamStore.set`` (range, whole numbers for integer
  parameters, finite) and ALWAYS echoed with PARAM_VALUE to every link: the new value, or
  the old one when refused, plus a STATUSTEXT with the reason (once for a run of
  identical retries). Changes made any other way
  (a preset writing all gains) are broadcast too.

Types and encoding: a parameter keeps its declared type whatever type the client sends:
``ParamDef.is_int`` → MAV_PARAM_TYPE_INT32, else MAV_PARAM_TYPE_REAL32. Values are
float-encoded C-cast style, as ArduPilot does (an INT32 value 3 travels as 3.0 in
``param_value``), which is what pymavlink users read, and what MAVSDK and QGroundControl
decode for ArduPilot autopilots. Incoming values are read the same way.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.links import Source

M = mavlink

PARAMS_PER_PUMP = 50
"""PARAM_VALUEs sent per tick while a list download is running."""

Send = Callable[[Source | None, Any], None]


class ParamService:
    """Serves a ParamStore over MAVLink."""

    def __init__(self, store: Any, send: Send, statustext: Callable[[int, str], None],
                 log: Callable[[str], None]) -> None:
        self.store = store
        self._send = send
        self._statustext = statustext
        self._log = log
        self._queue: deque[tuple[Source | None, int]] = deque()
        """(destination, index) still to send (None = every link)."""
        self._changed: dict[str, None] = {}
        self._setting = ""
        self._last_refusal: tuple = ()
        store.subscribe(self._on_change)

    @property
    def busy(self) -> bool:
        """Something is waiting to be sent."""
        return bool(self._queue) or bool(self._changed)

    def _on_change(self, name: str, value: float) -> None:
        if name != self._setting:
            self._changed[name] = None

    def value_message(self, name: str) -> Any:
        st = self.store
        d = st.definition(name)
        ptype = M.MAV_PARAM_TYPE_INT32 if d.is_int else M.MAV_PARAM_TYPE_REAL32
        return M.MAVLink_param_value_message(name.encode("ascii", "replace")[:16],
                                             float(st.get(name)), ptype, len(st),
                                             st.index_of(name))

    # ------------------------------------------------------------------ handlers
    def on_request_list(self, src: Source) -> None:
        key = src.key()
        q = self._queue
        # a new request from the same client restarts its download
        if any(d is not None and d.key() == key for d, _ in q):
            self._queue = deque((d, i) for d, i in q if d is None or d.key() != key)
        self._queue.extend((src, i) for i in range(len(self.store)))

    def on_request_read(self, m: Any, src: Source) -> None:
        st = self.store
        idx = int(m.param_index)
        if idx >= 0:
            if idx >= len(st):
                self._statustext(7, f"No parameter index {idx}")
                return
            name = st.name_at(idx)
        else:
            name = _name(m.param_id)
            if name not in st:
                # unanswered and unannounced, as ArduPilot: clients probe for names
                # (MAVSDK tries ArduPilot 4.7's and older names in turn)
                self._log(f"PARAM_REQUEST_READ of unknown parameter {name!r}")
                return
        self._send(src, self.value_message(name))

    def on_set(self, m: Any, src: Source) -> None:
        st = self.store
        name = _name(m.param_id)
        if name not in st:
            self._refused(f"Param set: unknown {name}", (name, None))
            self._log(f"PARAM_SET of unknown parameter {name!r} refused")
            return
        value = float(m.param_value)
        self._setting = name
        try:
            r = st.set(name, value)
        except Exception as exc:  # noqa: BLE001  (a listener's bug must not kill the link)
            self._log(f"PARAM_SET {name}: {exc!r}")
            self._statustext(3, f"Param {name}: internal error"[:50])
            return
        finally:
            self._setting = ""
        self._changed.pop(name, None)
        self._send(None, self.value_message(name))
        if not r.ok:
            reason = r.reason if math.isfinite(value) else f"{name}: value must be finite"
            self._refused(reason, (name, value))
            self._log(f"PARAM_SET refused: {reason}")

    def _refused(self, text: str, key: tuple) -> None:
        """Tell the pilot once: clients retry a refused set several times with the same
        value, and each retry deserves the echo but not another STATUSTEXT."""
        if key != self._last_refusal:
            self._last_refusal = key
            self._statustext(4, text[:50])

    def pump(self, n: int = PARAMS_PER_PUMP) -> None:
        """Send up to ``n`` queued PARAM_VALUEs (broadcast changes first)."""
        while self._changed and n > 0:
            name = next(iter(self._changed))
            del self._changed[name]
            if name in self.store:
                self._send(None, self.value_message(name))
            n -= 1
        q = self._queue
        st = self.store
        while q and n > 0:
            dest, idx = q.popleft()
            if idx < len(st):
                self._send(dest, self.value_message(st.name_at(idx)))
            n -= 1


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()
