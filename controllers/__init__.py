"""Control laws. Importing the package registers every law in controllers.base.REGISTRY."""
from controllers import feedforward, pid, psfb, replay  # noqa: F401  (registration side effect)
from controllers.base import REGISTRY, Controller, ControllerModel, make_controller  # noqa: F401
