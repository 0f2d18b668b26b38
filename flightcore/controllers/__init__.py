"""The thesis controllers behind one interface (see ``base``); importing this package
registers PID, integral backstepping and sliding mode in ``REGISTRY``. Controllers of
one's own register with ``register`` and load with ``plugins.load_plugin`` (module name or
file) or as ``mavquad.controllers`` entry points (``plugins.load_entry_points``)."""

from mavquad.flightcore.controllers import backstepping, pid, smc  # noqa: F401
from mavquad.flightcore.controllers.base import (
    REGISTRY,
    Controller,
    ControllerInputs,
    ModelInversionController,
    PDLaw,
    PlantModel,
    PluginError,
    pd_param_defs,
    register,
)

__all__ = ["REGISTRY", "Controller", "ControllerInputs", "ModelInversionController", "PDLaw",
           "PlantModel", "PluginError", "pd_param_defs", "register"]
