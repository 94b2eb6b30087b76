"""Control laws. Importing the package registers every law of every rig kind in controllers.base.REGISTRY."""
from . import calibrate, feedforward, fsfb, fsfb_sampled, maglev, pid, psfb, psfb_observer, psfb_sampled, replay  # noqa: F401  (registration)
from .base import REGISTRY, Controller, ControllerModel, make_controller  # noqa: F401
