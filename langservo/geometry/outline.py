"""Follow a target's whole outline while an occluder hides most of it: register the outline last seen
whole onto the visible rest.

In a place stage the carried object, held close to the eye-in-hand camera, covers more and more of the
container as the two are aligned. What stays visible may be a sliver beside the carried object, or two
parts on either side of it, and its centroid is not the container's. The container itself does not
change shape much: between frames its image moves by a small similarity (the camera translates and
turns about its optical axis, and its distance changes little). So the region seen while nothing hid
it (the outline) is moved onto the next frame by the similarity that best explains that frame: every
visible target pixel inside the moved outline, and as few of the outline's pixels as possible on pixels
seen as something else (neither target nor occluder). The moved outline is the target's amodal region.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class OutlineConfig:
    """steps_px / steps_rad / steps_scale: the search's step per level (coarse to fine) in shift (px),
    turn (rad) and relative scale; max_shift_px: the farthest the outline may move in one frame;
    miss_weight: cost of an outline pixel on a pixel seen as something else, against 1 for a visible
    target pixel the outline leaves out; min_explained: smallest share of the visible target the moved
    outline must hold; max_unexplained: largest share of the moved outline that may lie on pixels seen
    as something else. A fit that fails these is not used (the frame is measured as it is)."""

    steps_px: tuple[float, ...] = (4.0, 2.0, 1.0)
    steps_rad: tuple[float, ...] = (0.04, 0.02, 0.01)
    steps_scale: tuple[float, ...] = (0.0, 0.0, 0.0)
    max_shift_px: float = 24.0
    miss_weight: float = 1.0
    min_explained: float = 0.85
    max_unexplained: float = 0.2

    def __post_init__(self) -> None:
        levels = {len(self.steps_px), len(self.steps_rad), len(self.steps_scale)}
        if len(levels) != 1 or not self.steps_px:
            raise ValueError("steps_px, steps_rad and steps_scale need one (equal, nonzero) number of levels")
        if min(self.steps_px + self.steps_rad) <= 0 or min(self.steps_scale) < 0:
            raise ValueError("every shift and turn step must be > 0, every scale step >= 0 (0: scale fixed)")
        if not (self.max_shift_px > 0 and self.miss_weight > 0):
            raise ValueError(f"max_shift_px and miss_weight must be > 0, got {self.max_shift_px}, {self.miss_weight}")
        if not (0 < self.min_explained <= 1 and 0 <= self.max_unexplained < 1):
            raise ValueError("need 0 < min_explained <= 1 and 0 <= max_unexplained < 1")


@dataclass(frozen=True)
class Similarity:
    """x' = scale * R(angle) (x - centre) + centre + (tx, ty), image px; centre is the outline's centroid."""

    tx: float = 0.0
    ty: float = 0.0
    angle: float = 0.0
    scale: float = 1.0

    def params(self) -> np.ndarray:
        return np.array([self.tx, self.ty, self.angle, self.scale])

    def matrix(self, centre: tuple[float, float]) -> np.ndarray:
        """The 2x3 forward map of image px (as cv2.warpAffine takes it)."""
        c, s = self.scale * np.cos(self.angle), self.scale * np.sin(self.angle)
        a = np.array([[c, -s], [s, c]])
        cx, cy = centre
        b = np.array([cx, cy]) - a @ np.array([cx, cy]) + np.array([self.tx, self.ty])
        return np.column_stack([a, b])


def warp_outline(outline: np.ndarray, move: Similarity, centre: tuple[float, float]) -> np.ndarray:
    """The (H, W) bool `outline` moved by `move` about `centre` (nearest pixel)."""
    h, w = outline.shape
    out = cv2.warpAffine(outline.astype(np.uint8), move.matrix(centre), (w, h), flags=cv2.INTER_NEAREST)
    return out > 0


def outline_centre(outline: np.ndarray) -> tuple[float, float]:
    ys, xs = np.nonzero(outline)
    if xs.size == 0:
        raise ValueError("the outline is empty")
    return float(xs.mean()), float(ys.mean())


class _Cost:
    """The registration cost of a similarity, evaluated in a window around the outline's reach."""

    def __init__(self, outline: np.ndarray, visible: np.ndarray, occluder: np.ndarray,
                 start: Similarity, centre: tuple[float, float], config: OutlineConfig) -> None:
        h, w = outline.shape
        reach = warp_outline(outline, start, centre) | visible
        ys, xs = np.nonzero(reach)
        m = int(np.ceil(config.max_shift_px * 1.5)) + 2  # the shift plus what a turn or scale adds
        self.x0, self.y0 = max(0, int(xs.min()) - m), max(0, int(ys.min()) - m)
        x1, y1 = min(w, int(xs.max()) + m + 1), min(h, int(ys.max()) + m + 1)
        self.size = (x1 - self.x0, y1 - self.y0)
        window = (slice(self.y0, y1), slice(self.x0, x1))
        self.visible = visible[window]
        self.other = ~visible[window] & ~occluder[window]  # seen, and not the target
        self.outline = outline.astype(np.uint8)
        self.centre, self.weight = centre, config.miss_weight
        self.n_visible = int(visible.sum())

    def moved(self, move: Similarity) -> np.ndarray:
        m = move.matrix(self.centre)
        m[:, 2] -= (self.x0, self.y0)
        return cv2.warpAffine(self.outline, m, self.size, flags=cv2.INTER_NEAREST) > 0

    def __call__(self, move: Similarity) -> float:
        moved = self.moved(move)
        left_out = int(np.count_nonzero(self.visible & ~moved))
        wrong = int(np.count_nonzero(self.other & moved))
        return left_out + self.weight * wrong


def register_outline(outline: np.ndarray, visible: np.ndarray, occluder: np.ndarray,
                     starts: list[Similarity], config: OutlineConfig = OutlineConfig()
                     ) -> tuple[Similarity, np.ndarray] | None:
    """The similarity (about the outline's centroid) that moves the (H, W) bool `outline` onto this
    frame, and the moved outline (H, W) bool; None when no consistent fit is found.

    `visible`: the target's visible pixels; `occluder`: what hides it; `starts`: the searches' start
    points (last frame's similarity, and that plus last frame's motion), each searched coarse to fine by
    coordinate descent within `max_shift_px` of the first start."""
    if not (outline.shape == visible.shape == occluder.shape) or outline.ndim != 2:
        raise ValueError(f"outline, visible and occluder must be (H, W) of one shape, got {outline.shape}, "
                         f"{visible.shape}, {occluder.shape}")
    if not outline.any() or not visible.any() or not starts:
        return None
    centre = outline_centre(outline)
    cost = _Cost(outline, visible, occluder, starts[0], centre, config)
    origin = starts[0].params()
    best, best_cost = starts[0], cost(starts[0])
    for start in starts[1:]:
        c = cost(start)
        if c < best_cost:
            best, best_cost = start, c
    for level in range(len(config.steps_px)):
        steps = np.array([config.steps_px[level], config.steps_px[level], config.steps_rad[level],
                          config.steps_scale[level]])
        best, best_cost = _descend(cost, best, best_cost, steps, origin, config.max_shift_px)
    moved = warp_outline(outline, best, centre)
    explained = np.count_nonzero(visible & moved) / max(1, cost.n_visible)
    wrong = np.count_nonzero(moved & ~visible & ~occluder) / max(1, np.count_nonzero(moved))
    if explained < config.min_explained or wrong > config.max_unexplained:
        return None
    return best, moved


def _descend(cost: _Cost, best: Similarity, best_cost: float, steps: np.ndarray, origin: np.ndarray,
             max_shift: float, max_moves: int = 40) -> tuple[Similarity, float]:
    """Steepest descent over the 8 neighbours (+-step in each parameter) until none is better."""
    for _ in range(max_moves):
        p = best.params()
        trial: tuple[Similarity, float] | None = None
        for i in range(4):
            if steps[i] == 0:
                continue
            for sign in (-1.0, 1.0):
                q = p.copy()
                q[i] += sign * steps[i]
                if np.hypot(*(q[:2] - origin[:2])) > max_shift or q[3] <= 0.5:
                    continue
                move = Similarity(*q)
                c = cost(move)
                if c < best_cost and (trial is None or c < trial[1]):
                    trial = (move, c)
        if trial is None:
            break
        best, best_cost = trial
    return best, best_cost
