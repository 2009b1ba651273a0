"""A servo stage as data: its interaction, its rules in order, its finishing primitive.

    specs = stage_specs(plan)                  # grasp, then place / pour for object-object tasks
    stage = build_stage(specs[0], env, perception, (w, h), config)
    controller.run(robot, stage.measure, tolerance, on_step=stage.step, occluded=stage.target_occluded,
                   restarted=stage.restarted)

Every frame `Stage.measure` perceives the stage's prompts, runs the map filters in order on the
maps, computes the interaction's error, runs the error filters in order on it, and keeps what the
rules share across frames in `StageState`. Which rule a stage gets is membership of its lists
(`stage_rules`); a rule switched off in `TaskRunConfig` is left out of them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from langservo.control import StepRecord
from langservo.geometry import (
    ObjectGripperInteraction,
    ObjectObjectInteraction,
    SaliencyFeatures,
    StackedError,
)
from langservo.geometry.spec import ConstraintSpec
from langservo.perception import Perception
from langservo.pipeline.environment import PrimitiveOutcome, SelfMasking, TaskEnvironment
from langservo.pipeline.filters import (
    ArmMask,
    CarriedFallback,
    CarriedGate,
    CarriedMask,
    ClearOccluders,
    ErrorFilter,
    Frame,
    ImpliedP2L,
    LostNearGoal,
    MapFilter,
    OcclusionRule,
    ParAsAngle,
    SliverRule,
    StageRules,
    StageState,
    TargetGate,
    TrackOutline,
)
from langservo.pipeline.run_config import TaskRunConfig
from langservo.planning import Plan

Pixel = tuple[float, float]
Interaction = ObjectGripperInteraction | ObjectObjectInteraction


@dataclass
class StepEvent:
    """What one control iteration saw, for videos and progress bars.

    `maps`: saliency (H, W) float32 per feature source ("target", "carried") of this frame;
    `features`: the interaction's features by source; `error`: the stacked error (None when lost);
    `carried`: the carried object's region (H, W) bool as the stage measured it on its first frame
    (None: no carried object, or none found). That frame is the Jacobian estimate's, which is no step,
    and later frames do not segment it again.
    """

    stage: str
    record: StepRecord
    image: np.ndarray
    maps: dict[str, np.ndarray]
    features: dict[str, SaliencyFeatures]
    error: StackedError | None
    constraints: list[ConstraintSpec]
    carried: np.ndarray | None = None


OnStep = Callable[[StepEvent], None]


@dataclass(frozen=True)
class StageSpec:
    """One stage of a plan, before its first image: what it aligns and how it finishes.

    carries: object-object (the carried object onto the target) rather than object-gripper;
    primitive: the `TaskEnvironment` method that finishes it; source: the feature source whose point
    the primitive aims with (the gripper's or the carried object's)."""

    name: str
    prompts: dict[str, str]
    constraints: tuple[ConstraintSpec, ...]
    carries: bool
    primitive: str
    source: str


def stage_specs(plan: Plan) -> list[StageSpec]:
    """The plan's stages in order: the grasp (or the handle's pull), then for object-object tasks the
    place or pour of the carried object."""
    grasp = StageSpec("grasp", {"target": plan.prompts.carried or plan.prompts.target},
                      tuple(plan.grasp_constraints), carries=False,
                      primitive="pull" if plan.context == "pull-open" else "grasp", source="gripper")
    if plan.interaction != "object-object":
        return [grasp]
    name = "pour" if plan.context == "grasp-and-pour" else "place"
    place = StageSpec(name, {"target": plan.prompts.target, "carried": plan.prompts.carried or ""},
                      tuple(plan.place_constraints), carries=True, primitive=name, source="carried")
    return [grasp, place]


def stage_rules(spec: StageSpec, env: TaskEnvironment, interaction: Interaction, config: TaskRunConfig,
                width: int, perception: Perception | None = None) -> StageRules:
    """The rules of one stage, in the order they run, from `config` (a rule set to None/False is left out).
    A perception that judges its segmenter's results as partial itself (`judges_partial_results`, the
    background front-end) gets no sliver rule: its tracked region changes size when a result replaces it,
    which the rule would take for a sliver every frame after."""
    maps: list[MapFilter] = []
    if config.arm_mask and isinstance(env, SelfMasking):
        maps.append(ArmMask(env))
    if spec.carries:
        if config.gate is not None:
            maps.append(CarriedGate(config.gate))
        if config.carried_occluder:
            maps.append(CarriedMask())
        if config.carried_fallback:
            maps.append(CarriedFallback(interaction))
    if config.gate is not None:
        if config.clear_occluders:
            maps.append(ClearOccluders())
        maps.append(TargetGate(config.gate))
    if config.fill is not None:
        maps.append(config.fill)
    if config.track_outline is not None and spec.carries:
        maps.append(TrackOutline(config.track_outline))
    errors: list[ErrorFilter] = []
    if config.sliver is not None and not spec.carries and not getattr(perception, "judges_partial_results", False):
        errors.append(SliverRule(config.sliver))
    if config.implied_p2l:
        errors.append(ImpliedP2L())
    if config.round_target is not None:
        errors.append(config.round_target)
    if config.par_as_angle is not None:
        errors.append(ParAsAngle(config.par_as_angle))
    if config.hidden_behind_carried is not None and spec.carries:
        errors.append(config.hidden_behind_carried)
    occlusion: list[OcclusionRule] = []
    if config.touching_occluder is not None:
        occlusion.append(config.touching_occluder)
    radius = config.near_goal_radius(width)
    if radius is not None:
        occlusion.append(LostNearGoal(radius))
    return StageRules(maps, errors, occlusion)


@dataclass
class Stage:
    """One servo stage: perception -> map filters -> interaction error -> error filters -> UIBVS."""

    name: str
    prompts: dict[str, str]  # source -> phrase ("target", and "carried" in object-object)
    carries: bool  # object-object: the interaction needs the carried object's map until it is fixed
    interaction: Interaction
    rules: StageRules
    primitive: Callable[[Pixel | None], PrimitiveOutcome]
    source: str
    env: TaskEnvironment
    perception: Perception
    state: StageState
    on_step: OnStep | None = None
    frame: Frame | None = field(default=None, init=False)  # the last frame, for on_step

    def restarted(self) -> bool:
        """Did a segmenter result replace a tracked region on the last frame (an error jump, not motion)?"""
        return bool(getattr(self.perception, "replaced", False))

    def measure(self) -> np.ndarray | None:
        """This frame's error vector for the controller (None: the target is lost)."""
        inter = self.interaction
        sources = ["target"] + (["carried"] if self.carries and inter.features.get("carried") is None else [])
        image = self.env.camera_image()
        self._hint_static()
        maps = self.perception.saliency(image, [self.prompts[s] for s in sources])
        frame = self.frame = Frame(image, {s: maps[k] for k, s in enumerate(sources)})
        for map_filter in self.rules.map_filters:
            map_filter.apply(frame, self.state)
        if self.carries:
            err = inter.errors(frame.maps["target"], frame.maps.get("carried"))
        else:
            err = inter.errors(frame.maps["target"])
        frame.region = frame.maps["target"] >= self.state.threshold
        frame.target = inter.target
        for error_filter in self.rules.error_filters:
            err = error_filter.apply(err, frame, self.state)
        return self._keep(frame, err)

    def _hint_static(self) -> None:
        """Tell a tracking perception (`set_static`) what moves with the camera, as the rules found it."""
        hint = getattr(self.perception, "set_static", None)
        front = self.state.front()
        if callable(hint) and front is not None:
            hint(front)

    def _keep(self, frame: Frame, err: StackedError | None) -> np.ndarray | None:
        """Record the frame's outcome in the shared state and return the controller's vector."""
        state = self.state
        if err is not None:
            state.last_target_mask = frame.region
            state.hidden_frames = 0
            state.last_error = state.last_measured = err
            return err.vector
        if frame.hidden:
            # Aligned along the camera ray: zero error (the stage converges, the primitive lowers the
            # object onto what lies behind it); the last measured error stays on record.
            state.hidden_frames += 1
            return np.zeros(self.interaction.dim)
        state.last_error = None
        return None

    def target_occluded(self) -> bool:
        """Does a lost frame now mean "hidden" (the servo may go on on the predicted error)?"""
        return any(rule.hidden(self.state) for rule in self.rules.occlusion_rules)

    def aligned_features(self) -> tuple[SaliencyFeatures | None, SaliencyFeatures | None]:
        """(source, target) features where the servo aligned them, for the primitive's pixel."""
        return self.interaction.features.get(self.source), self.interaction.target

    def step(self, record: StepRecord) -> None:
        if self.on_step is None or self.frame is None:
            return
        self.on_step(StepEvent(self.name, record, self.frame.image, dict(self.frame.maps),
                               dict(self.interaction.features), self.state.last_error,
                               list(self.interaction.specs), self.state.carried_mask))


def build_stage(spec: StageSpec, env: TaskEnvironment, perception: Perception, size: tuple[int, int],
                config: TaskRunConfig, on_step: OnStep | None = None) -> Stage:
    """The stage `spec` for a camera of `size` (w, h) px, with its rules from `config`."""
    make = ObjectObjectInteraction if spec.carries else ObjectGripperInteraction
    interaction = make(list(spec.constraints), size, features=config.features)
    rules = stage_rules(spec, env, interaction, config, size[0], perception)
    return Stage(spec.name, dict(spec.prompts), spec.carries, interaction, rules, getattr(env, spec.primitive),
                 spec.source, env, perception, StageState(interaction.feature_config.threshold), on_step)
