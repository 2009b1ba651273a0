"""A slow segmenter in the background, KLT tracking in between: saliency maps at camera rate.

The segmenter works on one frame at a time (`perception.latency`: a worker thread, or a latency in
simulated time) while the control loop goes on. Every frame, each prompt's region is carried forward by
KLT tracking (`perception.classical`: corner features, a similarity transform, the region warped by it).
When a segmenter result arrives it is brought forward from the frame it was computed on to the current one
(latency compensation): features seeded in its region on that frame are tracked through every frame seen
since, and the region is warped by the transform they give. The result then replaces the tracked region;
one that overlaps the track by less than `reseed_iou` (IoU) re-seeds it on a new region (the track had slid
onto a neighbour or lost its target) and is logged as a disagreement, so drift never outlives one latency.
A track that loses its features returns an empty map until the next result: the runner coasts on the
Jacobian's prediction then, as for any lost frame.

A phrase with no result yet (the first frame of a stage: `reset` is called per stage) waits for one: the
robot stands still while the segmenter works, since there is nothing to servo on. With a latency of 0
every frame gets its own result and the maps are the segmenter's own. On a GPU the results simply come
every frame or two; nothing else changes.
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
    background is where an untextured object has corners); tracking: the KLT settings."""

    threshold: float = 0.5
    reseed_iou: float = 0.3
    seed_margin_px: int = 4
    tracking: TrackingConfig = TrackingConfig()

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"BackgroundConfig.threshold must be in (0, 1], got {self.threshold}")
        if not 0.0 <= self.reseed_iou <= 1.0:
            raise ValueError(f"BackgroundConfig.reseed_iou must be in [0, 1], got {self.reseed_iou}")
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
    _tracks: dict[str, Track] = field(default_factory=dict, init=False, repr=False)
    _known: set[str] = field(default_factory=set, init=False, repr=False)  # phrases with a result this stage
    _prev: np.ndarray | None = field(default=None, init=False, repr=False)
    _history: list[np.ndarray] = field(default_factory=list, init=False, repr=False)  # grey frames since the job's
    _frame: int = field(default=-1, init=False, repr=False)
    _submitted: int = field(default=-1, init=False, repr=False)  # frame of the last job
    _log: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.name = f"{self.segmenter.name}+track"
        self._log = self._fresh_log()

    def _fresh_log(self) -> dict[str, Any]:
        return {"frames": 0, "lost_frames": 0, "waits": 0, "wait_s": 0.0, "disagreements": 0, "results": []}

    def reset(self) -> None:
        self.segmenter.reset()
        self.scheduler.cancel()
        self._tracks.clear()
        self._known.clear()
        self._prev, self._history, self._frame, self._submitted = None, [], -1, -1
        self._log = self._fresh_log()

    def close(self) -> None:
        """Stop a worker thread, if the scheduler has one."""
        close = getattr(self.scheduler, "close", None)
        if close is not None:
            close()

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        prompts = check_prompts(prompts)
        frame = gray(image)
        self._frame += 1
        self._tracks = {p: t for p, t in self._tracks.items() if p in prompts}  # only what is asked is followed
        if self._prev is not None:
            for track in self._tracks.values():
                advance_track(track, self._prev, frame, self.config.tracking)
        self._prev = frame
        if self.scheduler.busy():
            self._history.append(frame)
        self._take(self.scheduler.poll(), prompts)
        if any(p not in self._known for p in prompts):
            self._wait_for_first(image, prompts, frame)
        if not self.scheduler.busy() and self._submitted != self._frame:
            self._submit(image, prompts, frame)
            self._take(self.scheduler.poll(), prompts)  # ready at once (no latency): this frame's own result
        maps = np.stack([self._render(p, frame.shape) for p in prompts])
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

    def _wait_for_first(self, image: np.ndarray, prompts: list[str], frame: np.ndarray) -> None:
        """Block (the robot still) until every prompt has a result: the running job's, then one on this frame."""
        t0 = self.scheduler.now()
        self._take(self.scheduler.wait(), prompts)
        if any(p not in self._known for p in prompts):
            self._submit(image, prompts, frame)
            self._take(self.scheduler.wait(), prompts)
        self._log["waits"] += 1
        self._log["wait_s"] += self.scheduler.now() - t0

    def _render(self, phrase: str, shape: tuple[int, int]) -> np.ndarray:
        track = self._tracks.get(phrase)
        return np.zeros(shape, np.float32) if track is None else self._render_track(track, shape)

    def _compensated(self, saliency: np.ndarray) -> Track:
        """A track of `saliency` (computed on the job's frame, `_history[0]`) brought to the current frame."""
        cfg = self.config
        region = saliency >= cfg.threshold
        where = region
        if cfg.seed_margin_px and region.any():
            size = 2 * cfg.seed_margin_px + 1
            where = cv2.dilate(region.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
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
                iou = region_iou(self._render_track(new, shape) >= cfg.threshold, old_region)
                entry["iou_with_track"][phrase] = round(iou, 3)
                self._log["disagreements"] += int(iou < cfg.reseed_iou)
            self._tracks[phrase] = new
            self._known.add(phrase)
        self._log["results"].append(entry)

    def _render_track(self, track: Track, shape: tuple[int, int]) -> np.ndarray:
        if not track.moved:  # a result of this very frame: the segmenter's map as it is
            return track.mask0.astype(np.float32)
        return render_track(track, shape, self.config.tracking)
