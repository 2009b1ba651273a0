"""langservo.control: uncalibrated IBVS (Broyden), waypoint mode, calibrated IBVS baseline, test plants.

    from langservo.control import UIBVS, UIBVSConfig, WaypointServo, ServoResult, StepRecord
    result = UIBVS(UIBVSConfig()).run(robot, measure, tolerance, on_step=None)

No dependency on the simulator: the controllers talk to `langservo.robot.Robot` only.
"""

from langservo.control.camera import CameraIntrinsics
from langservo.control.config import AdaptiveGain, IBVSConfig, NoiseHandling, UIBVSConfig, ViewKeeping, WaypointConfig
from langservo.control.ibvs import CalibratedIBVS
from langservo.control.interaction import (
    line_interaction_matrix,
    line_parameters,
    pixel_points_interaction_matrix,
    plane_through_line,
    point_interaction_matrix,
)
from langservo.control.jacobian import broyden_update, condition_number, damped_pinv
from langservo.control.types import ServoResult, ServoStatus, StepRecord
from langservo.control.uibvs import UIBVS, WaypointServo
from langservo.control.view import ImageWindow

__all__ = [
    "AdaptiveGain",
    "CalibratedIBVS",
    "CameraIntrinsics",
    "IBVSConfig",
    "ImageWindow",
    "NoiseHandling",
    "ServoResult",
    "ServoStatus",
    "StepRecord",
    "UIBVS",
    "UIBVSConfig",
    "ViewKeeping",
    "WaypointConfig",
    "WaypointServo",
    "broyden_update",
    "condition_number",
    "damped_pinv",
    "line_interaction_matrix",
    "line_parameters",
    "pixel_points_interaction_matrix",
    "plane_through_line",
    "plot_history",
    "point_interaction_matrix",
]


def plot_history(*args, **kwargs):  # noqa: D103 - thin lazy wrapper, see langservo.control.plot
    """Plot a servo history to PNG; imported lazily so `langservo.control` does not import matplotlib."""
    from langservo.control.plot import plot_history as _plot

    return _plot(*args, **kwargs)
