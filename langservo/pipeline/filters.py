"""The rules a servo stage applies to each frame: map filters, error filters and occlusion rules.

A stage (`pipeline.stages`) runs, on every frame, its map filters in order on the saliency maps
(`Frame.maps`), computes the interaction's error from the result, then runs its error filters in
order on that error. Its occlusion rules say whether a lost frame means "hidden" (the servo may go
on on the predicted error) rather than "gone". Each filter is a small class: its settings are a
frozen dataclass (what `TaskRunConfig` composes), its memory lives on the instance (one per stage),
and what several rules share across frames (the occluders' masks, the last target region, the last
error) lives in `StageState`. Leaving a filter out of a stage's list switches its rule off.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from langservo.geometry import ObjectObjectInteraction, SaliencyFeatures, StackedError, gripper_features
from langservo.geometry.amodal import AmodalConfig, fill_occluded
from langservo.geometry.gating import GateConfig, gate_region, touching
from langservo.geometry.outline import OutlineConfig, Similarity, register_outline
from langservo.pipeline.environment import SelfMasking


@dataclass
class StageState:
    """What a stage's rules know across frames (one per stage)."""

    threshold: float  # saliency at or above which a pixel belongs to a region
    self_mask: np.ndarray | None = None  # the arm's own pixels (static in an eye-in-hand view)
    carried_mask: np.ndarray | None = None  # the carried object's pixels (static too)
    gated: np.ndarray | None = None  # the target's last non-empty gated region
    last_target_mask: np.ndarray | None = None  # the target region of the last measured frame
    last_error: StackedError | None = None  # this frame's error (None when lost; kept over hidden frames)
    last_measured: StackedError | None = None  # the latest measured error (kept over lost frames)
    hidden_frames: int = 0  # frames in a row taken as hidden behind the carried object
    carried_fallback_used: bool = False

    def occluders(self) -> list[np.ndarray]:
        """The masks of what stands in front of the target: the arm, the carried object."""
        return [m for m in (self.self_mask, self.carried_mask) if m is not None]

    def front(self) -> np.ndarray | None:
        """The union of `occluders()` (H, W) bool, or None when there is none."""
        occluders = self.occluders()
        return np.logical_or.reduce(occluders) if occluders else None


@dataclass
class Frame:
    """One control frame as the rules see it. `maps`: (H, W) float saliency by source ("target", and
    "carried" until the carried object's features are fixed); `region`: the target's (H, W) bool region
    after the map filters; `target`: the interaction's target features of this frame; `hidden`: set by a
    rule that takes a lost target as aligned behind the carried object."""

    image: np.ndarray
    maps: dict[str, np.ndarray]
    region: np.ndarray | None = None
    target: SaliencyFeatures | None = None
    hidden: bool = False


class MapFilter(Protocol):
    def apply(self, frame: Frame, state: StageState) -> None:
        """Change `frame.maps` (and the shared `state`) in place."""
        ...


class ErrorFilter(Protocol):
    def apply(self, error: StackedError | None, frame: Frame, state: StageState) -> StackedError | None:
        """This frame's error after the rule (None: the target counts as lost)."""
        ...


class OcclusionRule(Protocol):
    def hidden(self, state: StageState) -> bool:
        """Does a target lost now count as hidden (rather than gone)?"""
        ...


def _with_vector(err: StackedError, vector: np.ndarray) -> StackedError:
    return StackedError(vector=vector, parts=err.parts, units=err.units, labels=err.labels)


# --- map filters ----------------------------------------------------------------------------------
class ArmMask:
    """The arm's own pixels are in front of any target: look them up once (they do not move in the view)."""

    def __init__(self, env: SelfMasking) -> None:
        self.env = env

    def apply(self, frame: Frame, state: StageState) -> None:
        if state.self_mask is None:
            state.self_mask = np.asarray(self.env.self_mask(), dtype=bool)


@dataclass(frozen=True)
class CarriedGate:
    """The carried object is one region: keep the components near its most salient one (no history:
    it is measured on the first frames only)."""

    gate: GateConfig = GateConfig()

    def apply(self, frame: Frame, state: StageState) -> None:
        if "carried" in frame.maps:
            frame.maps["carried"] = gate_region(frame.maps["carried"], state.threshold, None, self.gate)[0]


class CarriedMask:
    """The carried object stands in front of the target: its region is an occluder."""

    def apply(self, frame: Frame, state: StageState) -> None:
        if "carried" in frame.maps:
            state.carried_mask = frame.maps["carried"] >= state.threshold


class CarriedFallback:
    """An object held close to the camera may look unlike itself on the table: when the segmenter
    finds no carried object, it sits between the fingers, so the gripper's point stands in for it."""

    def __init__(self, interaction: ObjectObjectInteraction) -> None:
        self.interaction = interaction

    def apply(self, frame: Frame, state: StageState) -> None:
        carried = frame.maps.get("carried")
        if carried is None or (carried >= state.threshold).any():
            return
        h, w = carried.shape
        self.interaction.set_carried(gripper_features(w, h))
        state.carried_fallback_used = True
        state.carried_mask = None


class ClearOccluders:
    """What stands in front of the target (the arm, the carried object) cannot be target: cleared
    before the gate, a segmenter's spill onto them cannot bridge the gate to the hand."""

    def apply(self, frame: Frame, state: StageState) -> None:
        target = frame.maps["target"]
        for mask in (state.self_mask, state.carried_mask):
            if mask is not None:
                target = np.where(mask, 0.0, target)
        frame.maps["target"] = target


@dataclass(frozen=True)
class TargetGate:
    """A segmenter's stray blobs elsewhere neither pull the features nor stand in for a hidden target:
    keep the components near last frame's region (`geometry.gating`)."""

    gate: GateConfig = GateConfig()

    def apply(self, frame: Frame, state: StageState) -> None:
        gated, region = gate_region(frame.maps["target"], state.threshold, state.gated, self.gate)
        if region.any():
            state.gated = region
        frame.maps["target"] = gated


@dataclass(frozen=True)
class FillOccluded:
    """The target's outline hidden behind the arm or the carried object counts as target, so its
    centroid is that of the whole outline (`geometry.amodal.fill_occluded`; `amodal` None: the convex
    hull only, no ellipse through a visible rim)."""

    amodal: AmodalConfig | None = AmodalConfig()

    def apply(self, frame: Frame, state: StageState) -> None:
        occluder = state.front()
        if occluder is not None:
            frame.maps["target"] = fill_occluded(frame.maps["target"], occluder, state.threshold, self.amodal)


class TrackOutline:
    """A target partly hidden behind what stands in front of it keeps the outline it had when last seen
    whole: that outline, moved onto this frame (`geometry.outline.register_outline`), is its region, so
    its centroid does not follow a sliver beside the occluder. The moved outline joined with what shows
    of the target is the next frame's outline (a container's image changes shape as the camera passes
    over it), and the gate follows it too. A region clear of the occluders restarts the outline unless
    it is under `min_whole` of the outline's area (a sliver split off, not the target seen whole)."""

    def __init__(self, config: OutlineConfig | None = None, contact_px: int = 2, min_whole: float = 0.7) -> None:
        self.config, self.contact_px, self.min_whole = config or OutlineConfig(), contact_px, min_whole
        self.outline: np.ndarray | None = None  # the target's whole region on the last frame
        self.motion = Similarity()  # the outline's move on the last frame

    def apply(self, frame: Frame, state: StageState) -> None:
        target = frame.maps["target"]
        region = target >= state.threshold
        occluder = state.front()
        if occluder is None:
            occluder = np.zeros(region.shape, bool)
        visible = region & ~occluder
        if not visible.any():
            return
        if self.outline is None or not touching(visible, [occluder], self.contact_px):
            if self.outline is None or region.sum() >= self.min_whole * self.outline.sum():
                self.outline, self.motion = region.copy(), Similarity()
            return
        fit = register_outline(self.outline, visible, occluder, [Similarity(), self.motion], self.config)
        if fit is None:
            return
        self.motion, moved = fit
        self.outline = moved | visible
        out = np.array(target, dtype=np.float32, copy=True)
        out[self.outline] = np.maximum(out[self.outline], 1.0)
        frame.maps["target"] = out
        state.gated = self.outline.copy()


# --- error filters --------------------------------------------------------------------------------
@dataclass(frozen=True)
class SliverConfig:
    """min_area_ratio: a target region under this fraction of the largest of the last `window` measured
    ones counts as lost; window: measured frames compared with (0.5 s at 10 Hz)."""

    min_area_ratio: float = 0.5
    window: int = 5

    def __post_init__(self) -> None:
        if not 0.0 < self.min_area_ratio < 1.0:
            raise ValueError(f"SliverConfig.min_area_ratio must be in (0, 1), got {self.min_area_ratio}")
        if self.window < 1:
            raise ValueError(f"SliverConfig.window must be >= 1, got {self.window}")


class SliverRule:
    """A region that shrank to a fraction of its recent size within a few frames is a sliver the
    segmenter half found: its error is far off, so the frame counts as lost (the servo predicts)."""

    def __init__(self, config: SliverConfig = SliverConfig()) -> None:
        self.config = config
        self.areas: deque[int] = deque(maxlen=config.window)  # areas (px) of the frames let through

    def apply(self, error: StackedError | None, frame: Frame, state: StageState) -> StackedError | None:
        if error is None:
            return None
        assert frame.region is not None  # the stage sets the region before the error filters
        if self.areas and float(frame.region.sum()) < self.config.min_area_ratio * max(self.areas):
            return None
        self.areas.append(int(frame.region.sum()))
        return error


class ImpliedP2L:
    """A p2l row from a point that a p2p row also takes to the target's centre is implied by it (the
    centre lies on the target's axis): it counts as satisfied. Servoed, it adds only the axis's noise,
    which is all a round region has, and that held the p2p motion back. A p2l row alone stays."""

    def apply(self, error: StackedError | None, frame: Frame, state: StageState) -> StackedError | None:
        if error is None:
            return None
        centred = {spec.source for spec, _ in error.parts if spec.kind == "p2p" and spec.target == "target"}
        rows = [sl for spec, sl in error.parts if spec.kind == "p2l" and spec.target == "target"
                and spec.source in centred]
        if not rows:
            return error
        vector = error.vector.copy()
        for sl in rows:
            vector[sl] = 0.0
        return _with_vector(error, vector)


@dataclass(frozen=True)
class RoundTargetPar:
    """A region this round (major/minor eigenvalue ratio under `min_elongation`) has no reliable
    direction, its PCA axis turns with every view: its par rows count as satisfied."""

    min_elongation: float = 1.5

    def apply(self, error: StackedError | None, frame: Frame, state: StageState) -> StackedError | None:
        target = frame.target
        if error is None or target is None or target.lost or not target.elongation < self.min_elongation:
            return error
        vector = error.vector.copy()
        for spec, sl in error.parts:
            if spec.kind == "par" and spec.target == "target":
                vector[sl] = 0.0
        return _with_vector(error, vector)


@dataclass(frozen=True)
class ParAngleConfig:
    """seam: both frames' angles beyond it (rad) and of opposite signs is a crossing of +-90 deg;
    limit: the largest angle (rad) the unwrapped error may reach."""

    seam: float = np.pi / 3
    limit: float = 2 * np.pi / 3


class ParAsAngle:
    """The par error sin(theta) of two undirected lines has no slope at 90 deg and flips sign there
    from frame to frame: servo theta instead, continued across +-90 deg from the previous frame."""

    def __init__(self, config: ParAngleConfig = ParAngleConfig()) -> None:
        self.config = config
        self.previous: dict[int, float] = {}  # the last angle per error row

    def apply(self, error: StackedError | None, frame: Frame, state: StageState) -> StackedError | None:
        if error is None:
            return None
        vector = error.vector.copy()
        changed = False
        for spec, sl in error.parts:
            if spec.kind != "par":
                continue
            i = sl.start
            vector[i] = self._unwrap(i, float(np.arcsin(np.clip(vector[i], -1.0, 1.0))))
            changed = True
        return _with_vector(error, vector) if changed else error

    def _unwrap(self, row: int, theta: float) -> float:
        # Only across the seam: elsewhere theta stays in [-90, 90] deg, so that it never winds up.
        prev, seam = self.previous.get(row), self.config.seam
        if prev is not None and abs(prev) > seam and abs(theta) > seam and prev * theta < 0:
            theta += np.pi if prev > theta else -np.pi
        theta = float(np.clip(theta, -self.config.limit, self.config.limit))
        self.previous[row] = theta
        return theta


@dataclass(frozen=True)
class HiddenBehindCarried:
    """A target that vanishes behind the carried object, last seen touching it (within `contact_px`)
    less than the carried object's radius from alignment, is aligned with it along the camera ray."""

    contact_px: int = 2

    def apply(self, error: StackedError | None, frame: Frame, state: StageState) -> StackedError | None:
        if error is None and self._hidden(state):
            frame.hidden = True
        return error

    def _hidden(self, state: StageState) -> bool:
        carried, last, err = state.carried_mask, state.last_target_mask, state.last_error
        if carried is None or last is None or err is None:
            return False
        if not touching(last, [carried], self.contact_px):
            return False
        radius = float(np.sqrt(carried.sum() / np.pi))
        p2p = [err.vector[sl] for spec, sl in err.parts if spec.kind == "p2p"]
        return bool(p2p) and float(np.linalg.norm(p2p[0])) <= radius


# --- occlusion rules ------------------------------------------------------------------------------
@dataclass(frozen=True)
class TouchingOccluder:
    """A target last seen touching what stands in front of it (within `contact_px`) is hidden behind it."""

    contact_px: int = 3

    def hidden(self, state: StageState) -> bool:
        last = state.gated if state.gated is not None else state.last_target_mask
        return last is not None and touching(last, state.occluders(), self.contact_px)


@dataclass(frozen=True)
class LostNearGoal:
    """A target lost with every pixel error within `radius_px` of its goal is hidden: the camera is
    right over it, where the fingers cover it and a segmenter may drop it for a few frames."""

    radius_px: float  # at this stage's camera width

    def hidden(self, state: StageState) -> bool:
        err = state.last_measured
        if err is None:
            return False
        px = np.array([u == "px" for u in err.units])
        return bool(px.any()) and float(np.max(np.abs(err.vector[px]))) <= self.radius_px


@dataclass
class StageRules:
    """A stage's rules in the order they run (each list may be empty)."""

    map_filters: list[MapFilter] = field(default_factory=list)
    error_filters: list[ErrorFilter] = field(default_factory=list)
    occlusion_rules: list[OcclusionRule] = field(default_factory=list)
