"""The parameter protocol over every parameter of the flight core's ParamStore.

- PARAM_REQUEST_LIST: every parameter as PARAM_VALUE with ``param_index`` 0..count−1 in
  declaration order and ``param_count`` = count, to the requester, paced at
  ``PARAMS_PER_PUMP`` per tick (a list of ~100 goes out within a few ticks, well under
  0.5 s of wall time in real time).
- PARAM_REQUEST_READ: by index (``param_index`` ≥ 0) or by name (−1); unknown ones are
  not answered and not announced (as ArduPilot; clients probe names), only logged.
- PARAM_SET: validated by ``ParamStore.set`` (range, whole numbers for integer
  parameters, finite; compared as float32, so a range end such as ATC_ANGLE_MAX 80 can be
  set) and ALWAYS echoed with PARAM_VALUE to every link: the new value, or the old one
  when refused, plus a STATUSTEXT with the reason (once for a run of identical retries).
  Names are NUL-padded: only trailing NULs are stripped (" WP_SPD" is unknown).
  Changes made any other way (a preset writing all gains) are broadcast too.
- Storing: with a parameter file, the new value is in force at once but echoed only once
  the file holding it is durable (written by the bridge's
  :class:`~mavquad.flightcore.storage.StoreWriter` off the flight loop; a burst of sets is one
  write). A value that cannot be stored is set back (with whatever a preset changed with
  it) and refused: the old value is echoed with a STATUSTEXT "Param NAME: not saved
  (reason)".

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
from functools import partial
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge.links import Source

M = mavlink

PARAMS_PER_PUMP = 50
"""PARAM_VALUEs sent per tick while a list download is running."""

Send = Callable[[Source | None, Any], None]


class ParamService:
    """Serves a ParamStore over MAVLink."""

    def __init__(self, store: Any, send: Send, statustext: Callable[[int, str], None],
                 log: Callable[[str], None], storage: Any = None) -> None:
        self.store = store
        self.storage = storage
        """The bridge's StoreWriter (None: the file is written at once, in the loop)."""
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

    def value_message(self, name: str, value: float | None = None) -> Any:
        """PARAM_VALUE of ``name``: ``value``, or the value in force when None."""
        st = self.store
        d = st.definition(name)
        ptype = M.MAV_PARAM_TYPE_INT32 if d.is_int else M.MAV_PARAM_TYPE_REAL32
        v = st.get(name) if value is None else value
        return M.MAVLink_param_value_message(name.encode("ascii", "replace")[:16],
                                             float(v), ptype, len(st),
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
            self._refused(f"Param set: unknown {name!r}", (name, None))
            self._log(f"PARAM_SET of unknown parameter {name!r} refused")
            return
        value = float(m.param_value)
        before = st.values()
        self._setting = name
        try:
            with st.deferring_saves():
                r = st.set(name, value, as_float32=True)
            dirty = st.take_dirty()
        except Exception as exc:  # noqa: BLE001  (a listener's bug must not kill the link)
            self._log(f"PARAM_SET {name}: {exc!r}")
            self._statustext(3, f"Param {name}: internal error"[:50])
            self._send(None, self.value_message(name))  # what is in force now
            return
        finally:
            self._setting = ""
        self._changed.pop(name, None)
        if not r.ok:
            self._send(None, self.value_message(name))
            reason = r.reason if math.isfinite(value) else f"{name}: value must be finite"
            self._refused(reason, (name, value))
            self._log(f"PARAM_SET refused: {reason}")
            return
        path = st.path
        if not dirty or path is None:
            self._send(None, self.value_message(name))
            return
        after = st.values()
        undo = {n: v for n, v in before.items() if after.get(n) != v}
        if self.storage is None:
            try:
                st.save(path)
            except OSError as exc:
                self._saved(name, undo, after, exc)
                return
            self._saved(name, undo, after, None)
            return
        entries = st.file_entries()  # rendered in the writer's thread
        self.storage.submit(path, partial(st.render, entries),
                            partial(self._saved, name, undo, after))

    def _saved(self, name: str, undo: dict[str, float], after: dict[str, float],
               error: OSError | None) -> None:
        """The write holding a PARAM_SET finished: echo the value, or set back what the
        set changed (what nobody changed since) and refuse it."""
        st = self.store
        if error is None:
            # the value this write holds: a later set of the same name, still being
            # written, is echoed when its own write is durable
            self._send(None, self.value_message(name, after.get(name)))
            return
        why = getattr(error, "strerror", None) or str(error)
        self._setting = name
        try:
            for n, v in undo.items():
                if st.get(n) == after[n]:
                    st.set(n, v, save=False)
        finally:
            self._setting = ""
        if self.storage is not None and st.path is not None and self.storage.pending(st.path):
            # a later write holds the values just set back: write them as they are now
            self.storage.submit(st.path, partial(st.render, st.file_entries()))
        self._changed.pop(name, None)
        self._send(None, self.value_message(name))
        self._last_refusal = ()
        self._refused(f"Param {name}: not saved ({why})", (name, "save"))
        self._log(f"PARAM_SET {name}: not saved to {st.path}: {error}; set back to "
                  f"{st.get(name):g}")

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
    return str(raw).rstrip("\x00")
