"""A slow segmenter in the background, KLT tracking in between: saliency maps at camera rate.

The segmenter works on one frame at a time (`perception.latency`: a worker thread, or a latency in
simulated time) while the control loop goes on. Every frame, each prompt's region is carried forward by
KLT tracking (`perception.classical`: corner features, a similarity transform, the region warped by it).
When a segmenter result arrives it is brought forward from the frame it was computed on to the current one
(latency compensation): features seeded in its region on that frame are tracked through every frame seen
since, and the region is warped by the transform they give. The result then replaces the tracked region;
one that overlaps the track by less than `reseed_iou` (IoU) re-seeds it on a new region (the track had slid
onto a neighbour or lost its target) and is logged as a disagreement, so drift never outlives one latency.
A result whose region is under `partial_area_ratio` of the track's is held in doubt (a segmenter that half
found its target, as the servo's sliver rule says of a single frame): the track stays and the next result,
asked for at once, replaces it whatever its size.

Features on what moves with the camera (`set_static`: the arm, the carried object, which the stage knows)
would pull a track along with the camera: they are dropped and never seeded.

`tracked` says whether the last maps were tracked, `replaced` whether a result replaced a region followed
until then (the servo's error jumps there with no motion: the runner takes no Broyden update across it).

A phrase with no result yet (the first frame of a stage: `reset` is called per stage) waits for one: the
robot stands still while the segmenter works, since there is nothing to servo on. So does a track that
lost its features (a thin or untextured object, a fast view change) where the segmenter had found the
target (`wait_when_lost`): a servo holds still on a lost frame anyway, and within one latency it would
give the target up; the wait takes the running job's result, and when that does not bring the track
back, one on the current frame. A target the segmenter itself did not find gives lost frames as usual.

With a latency of 0 every frame gets its own result and the maps are the segmenter's own. On a GPU the
results simply come every frame or two; nothing else changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from langservo.perception.base import check_prompts
from langservo.perception.classical import Track, TrackingConfig, advance_track, gray, render_track, seed_track
from langservo.perception.latency import ModelResult, Scheduler, segmenter_job


@dataclass(frozen=True)
class BackgroundConfig:
    """threshold: a map's region (S >= threshold), as the feature extractor takes it; reseed_iou: a result
    whose region overlaps the track's by less than this re-seeds the track (logged as a disagreement);
    seed_margin_px: features are sought this far around the region too (its outline against the
    background is where an untextured object has corners); wait_when_lost: a track lost where the
    segmenter had found the target waits (the robot still) for a result instead of giving lost frames;
    partial_area_ratio: a result this much smaller than the track is doubted once (0: never);
    static_margin_px: how far around the pixels that move with the camera (`set_static`) no feature is kept;
    tracking: the KLT settings."""

    threshold: float = 0.5
    reseed_iou: float = 0.3
    seed_margin_px: int = 4
    wait_when_lost: bool = True
    partial_area_ratio: float = 0.5
    static_margin_px: int = 3
    tracking: TrackingConfig = TrackingConfig()

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"BackgroundConfig.threshold must be in (0, 1], got {self.threshold}")
        if not 0.0 <= self.reseed_iou <= 1.0:
            raise ValueError(f"BackgroundConfig.reseed_iou must be in [0, 1], got {self.reseed_iou}")
        if not 0.0 <= self.partial_area_ratio < 1.0:
            raise ValueError(f"BackgroundConfig.partial_area_ratio must be in [0, 1), got {self.partial_area_ratio}")
        if self.static_margin_px < 0:
            raise ValueError(f"BackgroundConfig.static_margin_px must be >= 0, got {self.static_margin_px}")
        if self.seed_margin_px < 0:
            raise ValueError(f"BackgroundConfig.seed_margin_px must be >= 0, got {self.seed_margin_px}")


def region_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two (H, W) bool regions (1 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


@dataclass
class BackgroundPerception:
    """`Perception` over a slow `segmenter` run by `scheduler`, with tracking in between (see the module)."""

    segmenter: Any  # Perception
    scheduler: Scheduler
    config: BackgroundConfig = field(default_factory=BackgroundConfig)
    name: str = field(default="", init=False)
    judges_partial_results: bool = field(default=True, init=False)  # `_doubt`: a stage needs no sliver rule
    _tracks: dict[str, Track] = field(default_factory=dict, init=False, repr=False)
    _known: set[str] = field(default_factory=set, init=False, repr=False)  # phrases with a result this stage
    _found: set[str] = field(default_factory=set, init=False, repr=False)  # ... whose last result had a region
    _prev: np.ndarray | None = field(default=None, init=False, repr=False)
    _history: list[np.ndarray] = field(default_factory=list, init=False, repr=False)  # grey frames since the job's
    _doubted: set[str] = field(default_factory=set, init=False, repr=False)  # phrases whose last result was doubted
    _after_tracked: bool = field(default=False, init=False, repr=False)  # `tracked` of the frame before
    _static: np.ndarray | None = field(default=None, init=False, repr=False)  # `set_static`, as given
    _static_zone: np.ndarray | None = field(default=None, init=False, repr=False)  # ... with its margin
    _rendered: dict[str, np.ndarray] = field(default_factory=dict, init=False, repr=False)  # this frame's maps
    tracked: bool = field(default=False, init=False)  # the last maps came from tracking, not a result on their frame
    replaced: bool = field(default=False, init=False)  # on the last frame a result replaced a region followed before
    _frame: int = field(default=-1, init=False, repr=False)
    _submitted: int = field(default=-1, init=False, repr=False)  # frame of the last job
    _log: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.name = f"{self.segmenter.name}+track"
        self._log = self._fresh_log()

    def _fresh_log(self) -> dict[str, Any]:
        return {"frames": 0, "lost_frames": 0, "waits": 0, "wait_s": 0.0, "disagreements": 0, "doubted": 0,
                "results": []}

    def reset(self) -> None:
        self.segmenter.reset()
        self.scheduler.cancel()
        self._tracks.clear()
        self._known.clear()
        self._found.clear()
        self._doubted.clear()
        self._rendered.clear()
        self.tracked = self.replaced = self._after_tracked = False
        self._static = self._static_zone = None
        self._prev, self._history, self._frame, self._submitted = None, [], -1, -1
        self._log = self._fresh_log()

    def close(self) -> None:
        """Stop a worker thread, if the scheduler has one."""
        close = getattr(self.scheduler, "close", None)
        if close is not None:
            close()

    def set_static(self, mask: np.ndarray | None) -> None:
        """Pixels (H, W) bool that move with the camera (the arm, a carried object in front of the target):
        features on them follow the camera, not the scene, so tracks drop them and none are seeded there."""
        if mask is None or not mask.any():
            self._static = self._static_zone = None
            self._rendered.clear()
            return
        if self._static is not None and np.array_equal(mask, self._static):
            return
        self._static = mask.copy()
        self._rendered.clear()
        size = 2 * self.config.static_margin_px + 1
        self._static_zone = cv2.dilate(mask.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        for track in self._tracks.values():
            track.alive &= ~self._on_static(track.points)

    def _on_static(self, points: np.ndarray) -> np.ndarray:
        zone = self._static_zone
        if zone is None or len(points) == 0:
            return np.zeros(len(points), bool)
        h, w = zone.shape
        u = np.clip(np.round(points[:, 0]).astype(int), 0, w - 1)
        v = np.clip(np.round(points[:, 1]).astype(int), 0, h - 1)
        return zone[v, u]

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        prompts = check_prompts(prompts)
        frame = gray(image)
        self._frame += 1
        self._after_tracked, self.replaced = self.tracked, False
        self._tracks = {p: t for p, t in self._tracks.items() if p in prompts}  # only what is asked is followed
        self._rendered.clear()
        if self._prev is not None:
            for track in self._tracks.values():
                advance_track(track, self._prev, frame, self.config.tracking)
        self._prev = frame
        if self.scheduler.busy():
            self._history.append(frame)
        self._take(self.scheduler.poll(), prompts)
        if self._missing(prompts, frame.shape):
            self._wait_for_result(image, prompts, frame)
        if not self.scheduler.busy() and self._submitted != self._frame:
            self._submit(image, prompts, frame)
            self._take(self.scheduler.poll(), prompts)  # ready at once (no latency): this frame's own result
        maps = np.stack([self._render(p, frame.shape) for p in prompts])
        self.tracked = any(self._tracks[p].moved for p in prompts if p in self._tracks)
        self._log["frames"] += 1
        self._log["lost_frames"] += int(not all(m.any() for m in maps))
        return maps

    def stage_log(self) -> dict[str, Any]:
        """What the runner records with the stage: frames, lost frames, waits and each result's timing."""
        log = {"mode": self.name, "scheduler": self.scheduler.mode,
               "latency": getattr(self.scheduler, "latency", None), **self._log}
        log["wait_s"] = round(float(log["wait_s"]), 3)
        log["results"] = list(log["results"])
        return log

    # --- internals -------------------------------------------------------------------------------
    def _submit(self, image: np.ndarray, prompts: list[str], frame: np.ndarray) -> None:
        self.scheduler.submit(segmenter_job(self.segmenter, image, prompts), self._frame, prompts)
        self._history = [frame]
        self._submitted = self._frame

    def _missing(self, prompts: list[str], shape: tuple[int, int]) -> bool:
        """Is a prompt without a result this stage, or (`wait_when_lost`) one whose found region no longer
        renders (its features lost, or too few of them agree on a transform)?"""
        if any(p not in self._known for p in prompts):
            return True
        threshold = self.config.threshold
        return self.config.wait_when_lost and any(
            p in self._found and not (self._render(p, shape) >= threshold).any() for p in prompts)

    def _wait_for_result(self, image: np.ndarray, prompts: list[str], frame: np.ndarray) -> None:
        """Block (the robot still) until `_missing` is over: the running job's result, then one on this frame."""
        t0 = self.scheduler.now()
        self._take(self.scheduler.wait(), prompts)
        if self._missing(prompts, frame.shape):
            self._submit(image, prompts, frame)
            self._take(self.scheduler.wait(), prompts)
        self._log["waits"] += 1
        self._log["wait_s"] += self.scheduler.now() - t0

    def _render(self, phrase: str, shape: tuple[int, int]) -> np.ndarray:
        """`phrase`'s map on the current frame, rendered once per frame and track (a RANSAC fit and a warp)."""
        if phrase not in self._rendered:
            track = self._tracks.get(phrase)
            self._rendered[phrase] = np.zeros(shape, np.float32) if track is None else self._render_track(track, shape)
        return self._rendered[phrase]

    def _compensated(self, saliency: np.ndarray) -> Track:
        """A track of `saliency` (computed on the job's frame, `_history[0]`) brought to the current frame."""
        cfg = self.config
        region = saliency >= cfg.threshold
        where = region
        if cfg.seed_margin_px and region.any():
            size = 2 * cfg.seed_margin_px + 1
            where = cv2.dilate(region.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        if self._static_zone is not None and self._static_zone.shape == where.shape:
            where = where & ~self._static_zone
        track = seed_track(np.asarray(saliency, np.float32), self._history[0], cfg.tracking, where)
        for prev, nxt in zip(self._history[:-1], self._history[1:]):
            advance_track(track, prev, nxt, cfg.tracking)
        return track

    def _take(self, result: ModelResult | None, prompts: list[str]) -> None:
        """Bring `result` to the current frame and let it replace the tracked regions it covers."""
        if result is None:
            return
        cfg = self.config
        entry: dict[str, Any] = {"frame": result.frame, "used_at_frame": self._frame,
                                 "latency_s": round(result.latency_s, 4), "compute_s": round(result.compute_s, 4),
                                 "frames_compensated": len(self._history) - 1, "iou_with_track": {}}
        shape = self._history[0].shape
        for k, phrase in enumerate(result.prompts):
            if phrase not in prompts:
                continue
            new = self._compensated(result.maps[k])
            old = self._tracks.get(phrase)
            if old is not None:
                old_region = self._render(phrase, shape) >= cfg.threshold
                new_region = self._render_track(new, shape) >= cfg.threshold
                iou = region_iou(new_region, old_region)
                entry["iou_with_track"][phrase] = round(iou, 3)
                if self._doubt(phrase, new_region, old_region):
                    entry.setdefault("doubted", []).append(phrase)
                    continue
                self._log["disagreements"] += int(iou < cfg.reseed_iou)
            self._doubted.discard(phrase)
            # A jump only where the last maps were tracked: at latency 0 each frame has its own result.
            self.replaced = self.replaced or (old is not None and self._after_tracked)
            self._tracks[phrase] = new
            self._rendered.pop(phrase, None)
            self._known.add(phrase)
            if bool((result.maps[k] >= cfg.threshold).any()):
                self._found.add(phrase)
            else:
                self._found.discard(phrase)
        self._log["results"].append(entry)

    def _doubt(self, phrase: str, new_region: np.ndarray, old_region: np.ndarray) -> bool:
        """Keep the track against a result whose region is a fraction of it (once: the next result decides)."""
        ratio = self.config.partial_area_ratio
        if phrase in self._doubted or not old_region.any() or new_region.sum() >= ratio * old_region.sum():
            return False
        self._doubted.add(phrase)
        self._log["doubted"] += 1
        return True

    def _render_track(self, track: Track, shape: tuple[int, int]) -> np.ndarray:
        if not track.moved:  # a result of this very frame: the segmenter's map as it is
            return track.mask0.astype(np.float32)
        return render_track(track, shape, self.config.tracking)
