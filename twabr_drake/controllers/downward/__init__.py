"""The damping controller of the hanging robot (theta = pi): not a loop controller
of the registry (it holds the downward position, it does not balance)."""

from twabr_drake.controllers.downward.design import (HOLD_POLES, DownwardDesign,  # noqa: F401
                                                     design_downward_damping, pendulum_mode)
