"""The emulator's MAVLink face: :class:`Bridge` turns MAVLink from any number of links
into FlightController calls and builds telemetry from ``fc.telemetry()``.

Modules: ``bridge`` (the Bridge: dispatch, streams, services), ``links`` (UDP, serial,
TCP transports), ``frames`` (the one NED/FRD ↔ NWU/FLU and local ↔ global conversion),
``telemetry`` (one builder per outgoing message, default rates, stream groups),
``commands`` (COMMAND_LONG/INT), ``params`` (parameter protocol), ``missions`` (mission
protocol and file), ``setpoints`` (attitude/position/stick setpoints), ``tlog``.
"""

from mavquad.mavlink_bridge.bridge import Bridge

__all__ = ["Bridge"]
