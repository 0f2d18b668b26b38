"""The thesis controllers behind one interface (see ``base``); importing this package
registers PID, integral backstepping and sliding mode in ``REGISTRY``."""

from flightcore.controllers import backstepping, pid, smc  # noqa: F401
from flightcore.controllers.base import REGISTRY, Controller, ControllerInputs, PlantModel

__all__ = ["REGISTRY", "Controller", "ControllerInputs", "PlantModel"]
