"""Attention interactions: per-frame error builders from saliency maps.

Paper, "Attention Interaction":
- object-gripper: one prompt (the target); its features come from the saliency map each frame,
  the gripper side is the heuristic point f1 and the vertical centre line.
- object-object: two prompts (carried object l1, target l2). The carried object is static in
  the eye-in-hand view, so its features are computed once and reused; the target's are updated
  every frame.

Both keep the previous frame's target features so that line directions do not flip by 180 deg
between frames (which would flip the sign of p2l/l2l errors under the controller).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from langservo.geometry.constraints import StackedError, constraint_errors, error_layout, tolerances_for
from langservo.geometry.features import SaliencyFeatures, gripper_features, saliency_features
from langservo.geometry.spec import ConstraintSpec

INTERACTIONS: tuple[str, ...] = ("object-gripper", "object-object")


@dataclass(frozen=True)
class FeatureConfig:
    """How saliency maps become features (see `saliency_features`)."""

    threshold: float = 0.5
    largest_component: bool = False
    endpoint_sigmas: float = 2.0
    min_area: int = 1

    def extract(self, S: np.ndarray, previous: SaliencyFeatures | None = None) -> SaliencyFeatures:
        return saliency_features(
            S,
            threshold=self.threshold,
            previous=previous,
            largest_component=self.largest_component,
            endpoint_sigmas=self.endpoint_sigmas,
            min_area=self.min_area,
        )


def _image_size(image_size: int | tuple[int, int]) -> tuple[int, int]:
    if isinstance(image_size, (int, np.integer)):
        w = h = int(image_size)
    else:
        if len(image_size) != 2:
            raise ValueError(f"image_size must be an int or (width, height), got {image_size!r}")
        w, h = int(image_size[0]), int(image_size[1])
    if w <= 0 or h <= 0:
        raise ValueError(f"image size must be positive, got {image_size!r}")
    return w, h


def _check_map(S: np.ndarray, size: tuple[int, int] | None, what: str) -> np.ndarray:
    arr = np.asarray(S)
    if arr.ndim != 2:
        raise ValueError(f"{what} saliency map must be (H, W), got shape {arr.shape}")
    if size is not None and arr.shape != (size[1], size[0]):
        raise ValueError(
            f"{what} saliency map has shape {arr.shape} but the image is {size[0]}x{size[1]} "
            f"(expected (H, W) = ({size[1]}, {size[0]})); resize the map to the camera image"
        )
    return arr


def _check_sources(specs: Sequence[ConstraintSpec], allowed: set[str], interaction: str) -> list[ConstraintSpec]:
    specs = list(specs)
    error_layout(specs)  # non-empty, all ConstraintSpec
    for spec in specs:
        bad = {spec.source, spec.target} - allowed
        if bad:
            raise ValueError(
                f"{interaction} interaction has no {', '.join(sorted(bad))} features; constraint {spec} "
                f"must bind only {', '.join(sorted(allowed))}"
            )
    return specs


class _ErrorLayout:
    """Error size and tolerances of an interaction's constraint list (shared by both kinds)."""

    specs: list[ConstraintSpec]
    l2l_summed: bool
    feature_config: FeatureConfig
    target: SaliencyFeatures | None
    _reference: SaliencyFeatures | None

    def _update_target(self, S: np.ndarray) -> SaliencyFeatures:
        """Target features of this frame, oriented like the last good ones."""
        current = self.feature_config.extract(S, self._reference)
        self.target = current
        if not current.lost:
            # the last good features stay the orientation reference across lost frames
            self._reference = current
        return current

    @property
    def dim(self) -> int:
        """Length M of the error vector."""
        return len(error_layout(self.specs, self.l2l_summed)[1])

    def tolerances(self, px: float = 1.0, sine: float = 0.01) -> np.ndarray:
        """(M,) convergence thresholds, available before the first frame."""
        return tolerances_for(self.specs, px=px, sine=sine, l2l_summed=self.l2l_summed)


class ObjectGripperInteraction(_ErrorLayout):
    """Errors of gripper-vs-target constraints from the target's saliency map, frame by frame.

    Args:
        specs: constraints binding "gripper" and "target" only.
        image_size: camera image size, an int (square) or (width, height) px.
        features: how maps become features.
        gripper: gripper features to use instead of `gripper_features(W, H)`.
        l2l_summed: use the paper's scalar l2l instead of the stacked default.
    """

    def __init__(
        self,
        specs: Sequence[ConstraintSpec],
        image_size: int | tuple[int, int],
        features: FeatureConfig = FeatureConfig(),
        gripper: SaliencyFeatures | None = None,
        l2l_summed: bool = False,
    ) -> None:
        self.specs = _check_sources(specs, {"gripper", "target"}, "object-gripper")
        self.image_size = _image_size(image_size)
        self.feature_config = features
        self.l2l_summed = l2l_summed
        self.gripper = gripper if gripper is not None else gripper_features(*self.image_size)
        self.target: SaliencyFeatures | None = None
        self._reference: SaliencyFeatures | None = None

    @property
    def features(self) -> dict[str, SaliencyFeatures]:
        """Features of the last frame by source name (for drawing); no "target" before the first frame."""
        out = {"gripper": self.gripper}
        if self.target is not None:
            out["target"] = self.target
        return out

    def reset(self) -> None:
        """Forget the previous frame (new episode)."""
        self.target = None
        self._reference = None

    def errors(self, target_map: np.ndarray) -> StackedError | None:
        """Stacked error for this frame, or None when the target is lost.

        `target_map`: (H, W) float saliency of the target prompt at the image size.
        """
        S = _check_map(target_map, self.image_size, "target")
        current = self._update_target(S)
        if current.lost:
            return None
        return constraint_errors(self.specs, {"gripper": self.gripper, "target": current}, self.l2l_summed)


class ObjectObjectInteraction(_ErrorLayout):
    """Errors of carried-object-vs-target constraints, frame by frame.

    The carried object's features are computed from the first `carried_map` that gives a
    usable region and then reused (it does not move in the eye-in-hand view); later carried
    maps are ignored until `reset`. The target's features are recomputed every frame.

    Args:
        specs: constraints binding "carried" and "target" (and "gripper", if needed, from `image_size`
            or the map size).
        image_size: optional int or (width, height) to check map sizes against.
        features: how maps become features.
        l2l_summed: use the paper's scalar l2l instead of the stacked default.
    """

    def __init__(
        self,
        specs: Sequence[ConstraintSpec],
        image_size: int | tuple[int, int] | None = None,
        features: FeatureConfig = FeatureConfig(),
        l2l_summed: bool = False,
    ) -> None:
        self.specs = _check_sources(specs, {"carried", "target", "gripper"}, "object-object")
        self.image_size = _image_size(image_size) if image_size is not None else None
        self.feature_config = features
        self.l2l_summed = l2l_summed
        self.carried: SaliencyFeatures | None = None
        self.target: SaliencyFeatures | None = None
        self._reference: SaliencyFeatures | None = None
        self.carried_updates = 0  # how many times the carried features were computed (1 once fixed)

    @property
    def features(self) -> dict[str, SaliencyFeatures]:
        """Features of the last frame by source name (for drawing)."""
        out: dict[str, SaliencyFeatures] = {}
        if self.carried is not None:
            out["carried"] = self.carried
        if self.target is not None:
            out["target"] = self.target
        if self.image_size is not None and any("gripper" in (s.source, s.target) for s in self.specs):
            out["gripper"] = gripper_features(*self.image_size)
        return out

    def reset(self) -> None:
        """Forget the carried object's features and the previous frame (new grasp or episode)."""
        self.carried = None
        self.target = None
        self._reference = None
        self.carried_updates = 0

    def set_carried(self, carried: SaliencyFeatures) -> None:
        """Fix the carried object's features directly (e.g. computed at grasp time)."""
        if carried.lost:
            raise ValueError(f"cannot fix lost carried-object features ({carried.reason})")
        self.carried = carried
        self.carried_updates += 1

    def errors(self, target_map: np.ndarray, carried_map: np.ndarray | None = None) -> StackedError | None:
        """Stacked error for this frame, or None when the target or the carried object is lost.

        Args:
            target_map: (H, W) float saliency of the target prompt (l2).
            carried_map: (H, W) float saliency of the carried-object prompt (l1); needed until the
                carried features have been fixed, ignored afterwards.
        """
        S = _check_map(target_map, self.image_size, "target")
        size = self.image_size or (S.shape[1], S.shape[0])
        if self.carried is None:
            if carried_map is None:
                raise ValueError(
                    "object-object interaction needs the carried object's saliency map on the first frame "
                    "(errors(target_map, carried_map)) or set_carried(features)"
                )
            carried = self.feature_config.extract(_check_map(carried_map, size, "carried"))
            if carried.lost:
                return None  # try again with the next frame's carried map
            self.set_carried(carried)
        current = self._update_target(S)
        if current.lost:
            return None
        assert self.carried is not None
        feats = {"carried": self.carried, "target": current, "gripper": gripper_features(*size)}
        return constraint_errors(self.specs, feats, self.l2l_summed)


def interaction_for_specs(specs: Sequence[ConstraintSpec]) -> str:
    """"object-object" when a constraint binds the carried object's features, else "object-gripper"."""
    return "object-object" if any("carried" in (s.source, s.target) for s in specs) else "object-gripper"


def make_interaction(
    interaction: str | None,
    specs: Sequence[ConstraintSpec],
    image_size: int | tuple[int, int],
    features: FeatureConfig = FeatureConfig(),
    l2l_summed: bool = False,
) -> ObjectGripperInteraction | ObjectObjectInteraction:
    """The error builder for one servo stage: its interaction type ("object-gripper" or
    "object-object"; None infers it from the specs' sources) and constraint list.

    Note that a plan's grasp stage is object-gripper even in an object-object task (the gripper
    goes to the object to pick up, whose map is then the "target" map); its place stage is
    object-object (carried map = l1, target map = l2).
    """
    if interaction is None:
        interaction = interaction_for_specs(specs)
    if interaction == "object-gripper":
        return ObjectGripperInteraction(specs, image_size, features=features, l2l_summed=l2l_summed)
    if interaction == "object-object":
        return ObjectObjectInteraction(specs, image_size, features=features, l2l_summed=l2l_summed)
    raise ValueError(f"unknown interaction {interaction!r}; expected one of {', '.join(INTERACTIONS)}")
