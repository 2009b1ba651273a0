"""langservo.control: uncalibrated IBVS (Broyden), waypoint mode, calibrated IBVS baseline, test plants.

    from langservo.control import UIBVS, UIBVSConfig, WaypointServo, ServoResult, StepRecord
    result = UIBVS(UIBVSConfig()).run(robot, measure, tolerance, on_step=None)

No dependency on the simulator: the controllers talk to `langservo.robot.Robot` only. The names load
on first access (see `langservo.lazy`), so `plot_history` imports matplotlib only when it is used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "CameraIntrinsics": "camera",
    "AdaptiveGain": "config", "IBVSConfig": "config", "NoiseHandling": "config", "UIBVSConfig": "config",
    "ViewKeeping": "config", "WaypointConfig": "config",
    "CalibratedIBVS": "ibvs",
    "line_interaction_matrix": "interaction", "line_parameters": "interaction",
    "pixel_points_interaction_matrix": "interaction", "plane_through_line": "interaction",
    "point_interaction_matrix": "interaction",
    "broyden_update": "jacobian", "condition_number": "jacobian", "damped_pinv": "jacobian",
    "plot_history": "plot",
    "ServoResult": "types", "ServoStatus": "types", "StepRecord": "types",
    "UIBVS": "uibvs", "WaypointServo": "uibvs",
    "ImageWindow": "view",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .camera import CameraIntrinsics
    from .config import AdaptiveGain, IBVSConfig, NoiseHandling, UIBVSConfig, ViewKeeping, WaypointConfig
    from .ibvs import CalibratedIBVS
    from .interaction import (
        line_interaction_matrix,
        line_parameters,
        pixel_points_interaction_matrix,
        plane_through_line,
        point_interaction_matrix,
    )
    from .jacobian import broyden_update, condition_number, damped_pinv
    from .plot import plot_history
    from .types import ServoResult, ServoStatus, StepRecord
    from .uibvs import UIBVS, WaypointServo
    from .view import ImageWindow

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
