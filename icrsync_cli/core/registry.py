"""The controller registry: every controller by its short name.

It imports each controller's module, and none of them imports it back.
"""

from __future__ import annotations

from .control_types import Controller
from .controllers import NaiveController, SMOptions, SynchronizedController
from .coping import Coping, CopingOptions
from .model import Rover
from .stop_steer import SSOptions, StopSteerController
from .to_controller import TimeOptimalController
from .to_options import TOOptions

CONTROLLERS = ("sm", "nm", "to", "ss")


def make_controller(name: str, rover: Rover, mode: str, **options) -> Controller:
    """Build a controller by its short name: ``sm``, ``nm``, ``to`` (time-optimal) or
    ``ss`` (stop-and-steer).

    The controller is built from ``rover.nominal``: the declared limits, without the
    simulated plant and faults, which it may learn of only through measurements.
    """
    rover = rover.nominal
    if name in ("sm", "to"):
        if name == "sm":
            inner = SynchronizedController(rover, mode, SMOptions(**options))
        else:
            inner = TimeOptimalController(rover, mode, TOOptions(**options))
        options = CopingOptions.for_rate_noise(rover.sensors.rate_noise)
        return Coping(inner, rover.steering, rover.controller.T, options)
    if name == "ss":
        return StopSteerController(rover, mode, SSOptions(**options))
    if name == "nm":
        if options:
            raise ValueError(f"controller 'nm' takes no options, got {sorted(options)}")
        return NaiveController(rover, mode)
    raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}")
