"""How `run_task` servoes: the controller settings, tolerances, and the configs of the stages' rules.

`TaskRunConfig` composes the settings of every rule in `pipeline.filters`; a rule set to None (or
False) is left out of the stages (`pipeline.stages.stage_rules` says which stage gets which rule).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

from langservo.control import UIBVSConfig
from langservo.control.config import AdaptiveGain
from langservo.geometry import FeatureConfig
from langservo.geometry.gating import GateConfig
from langservo.geometry.outline import OutlineConfig
from langservo.pipeline.axes import POINT_AXES, ROTATION_AXIS
from langservo.pipeline.filters import (
    FillOccluded,
    HiddenBehindCarried,
    ParAngleConfig,
    RoundTargetPar,
    SliverConfig,
    TouchingOccluder,
)
from langservo.pixels import REFERENCE_WIDTH, at_width

# The paper's Panda set-up servoes at about 10 Hz; these are the controller settings tuned for it
# (Cartesian camera-frame velocities): a gain of 1.5 /s (15% of the error per 0.1 s step) rising to
# 3 /s near the goal, exploration moves of 1 cm / 0.06 rad that give well-conditioned Jacobians at
# 20-35 cm from the table, and a 25 s budget per stage. A target that slips behind the fingers or
# the carried object is followed on the Jacobian's prediction for up to 3 s; a target lost anywhere
# else is coasted on the prediction (not held still) for up to 8 frames before the stage gives up.
PANDA_SERVO = UIBVSConfig(
    dt=0.1,
    gain=1.5,
    adaptive_gain=AdaptiveGain(gain_zero=3.0, gain_inf=1.5, slope_zero=0.3),
    max_iterations=250,
    settle_steps=2,
    divergence_steps=15,
    max_lost_frames=8,
    max_reestimations=2,
    max_predicted_frames=30,
    coast_lost=True,
    noise=None,  # NoiseHandling (issue #28) is not measured on the simulator suite: off
)


@dataclass(frozen=True)
class TaskRunConfig:
    """How `run_task` servoes and when a stage counts as converged.

    Tolerances are given at `reference_width` (the paper's camera) and scaled with the image width, so
    a small test camera gets proportionally smaller pixel thresholds (at least 1 px). Linear settings
    are in m (per step / per exploration move), angular ones in rad.

    The rules (`pipeline.filters`; None or False leaves a rule out):
      arm_mask: the arm's own pixels (an environment's `self_mask`) are an occluder.
      carried_occluder: the carried object's region is an occluder (place stage).
      gate: keep the target's (and the carried object's) region to the components near last frame's
        (`geometry.gating`); None: the whole above-threshold map, as in the paper.
      clear_occluders: with a gate, clear the occluders' pixels from the target's map before gating.
      carried_fallback: when no carried object is segmented, the gripper's point stands in for it;
        False: wait for a frame where it is found.
      fill: count the target's outline hidden behind an occluder as target (`FillOccluded.amodal`
        None: the convex hull only).
      track_outline: place / pour stage: a container partly hidden behind the carried object keeps the
        outline it had when last seen whole, moved onto each frame (`pipeline.filters.TrackOutline`).
      sliver: grasp stage only (in the place stage the carried object covers half the container from
        one exploratory move to the next, and dropping those views leaves the Jacobian unexplored).
      implied_p2l: a p2l row beside a p2p row from the same point to the target counts as satisfied.
      round_target: par rows of a round target count as satisfied.
      par_as_angle: servo the par angle, continued across +-90 deg, instead of its sine.
      hidden_behind_carried: place stage: a target vanished behind the carried object is aligned.
      touching_occluder: a target lost while touching an occluder is hidden, not gone.
      lost_near_goal_px: a target lost while every pixel error was within this many px (at
        `reference_width`) of its goal is hidden too; the servo goes on on the Jacobian's prediction
        (up to `servo.max_predicted_frames`), which near the goal is accurate.
    """

    servo: UIBVSConfig = PANDA_SERVO
    tolerance_px: float = 3.0
    tolerance_sine: float = 0.02
    reference_width: int = REFERENCE_WIDTH
    explore_linear: float = 0.01
    explore_angular: float = 0.06
    max_step_linear: float = 0.012
    max_step_angular: float = 0.08
    point_axes: tuple[str, ...] = POINT_AXES
    rotation_axis: str = ROTATION_AXIS
    features: FeatureConfig = FeatureConfig()
    check_holding: bool = True
    arm_mask: bool = True
    carried_occluder: bool = True
    gate: GateConfig | None = GateConfig()
    clear_occluders: bool = True
    carried_fallback: bool = True
    fill: FillOccluded | None = FillOccluded()
    track_outline: OutlineConfig | None = OutlineConfig()
    sliver: SliverConfig | None = SliverConfig()
    implied_p2l: bool = True
    round_target: RoundTargetPar | None = RoundTargetPar()
    par_as_angle: ParAngleConfig | None = ParAngleConfig()
    hidden_behind_carried: HiddenBehindCarried | None = HiddenBehindCarried()
    touching_occluder: TouchingOccluder | None = TouchingOccluder()
    lost_near_goal_px: float | None = 20.0

    def __post_init__(self) -> None:
        for name in ("tolerance_px", "tolerance_sine", "explore_linear", "explore_angular", "max_step_linear",
                     "max_step_angular"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TaskRunConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.reference_width < 1:
            raise ValueError("reference_width must be >= 1")
        if self.lost_near_goal_px is not None and not self.lost_near_goal_px > 0:
            raise ValueError(f"TaskRunConfig.lost_near_goal_px must be > 0 or None, got {self.lost_near_goal_px}")

    def pixel_tolerance(self, width: int) -> float:
        return max(1.0, at_width(self.tolerance_px, width, self.reference_width))

    def near_goal_radius(self, width: int) -> float | None:
        """`lost_near_goal_px` at an image `width` px wide (None when off)."""
        if self.lost_near_goal_px is None:
            return None
        return at_width(self.lost_near_goal_px, width, self.reference_width)

    def servo_for(self, axes: Sequence[str], control_space: str) -> UIBVSConfig:
        """The UIBVS settings for one stage's axes (per-axis exploration and step sizes)."""
        if control_space != "cartesian":
            return self.servo
        explore = [self.explore_angular if a.startswith("w") else self.explore_linear for a in axes]
        step = [self.max_step_angular if a.startswith("w") else self.max_step_linear for a in axes]
        return dataclasses.replace(self.servo, explore_step=explore, max_step=step)
