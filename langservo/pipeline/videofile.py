"""Videos of the eye-in-hand view (MP4 through imageio-ffmpeg, or GIF)."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from langservo.atomic import replace_into

VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".gif")


@dataclass
class VideoRecorder:
    """Collects RGB frames and writes them once, atomically, as MP4 or GIF (by file suffix).

    Frames are kept in memory (a servo run of a few hundred frames is tens of MB), and writing once
    means an interrupted run never leaves a truncated video behind.
    """

    path: Path
    fps: float = 10.0
    every: int = 1  # keep every n-th frame
    frames: list[np.ndarray] = field(default_factory=list, init=False, repr=False)
    _seen: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.path.suffix.lower() not in VIDEO_SUFFIXES:
            raise ValueError(f"video path {self.path} must end in .mp4 or .gif")

    def add(self, frame: np.ndarray) -> None:
        """Add an (H, W, 3) uint8 frame."""
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"video frames must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self._seen % self.every == 0:
            self.frames.append(np.ascontiguousarray(frame))
        self._seen += 1

    def write(self) -> Path | None:
        """Write the video; returns its path, or None when no frame was added."""
        import imageio.v3 as iio

        if not self.frames:
            return None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Frame sizes can differ between stages; pad to the largest so one video holds all.
        h = max(f.shape[0] for f in self.frames)
        w = max(f.shape[1] for f in self.frames)
        h, w = h + h % 2, w + w % 2  # H.264 wants even sizes
        stack = np.zeros((len(self.frames), h, w, 3), np.uint8)
        for i, f in enumerate(self.frames):
            stack[i, : f.shape[0], : f.shape[1]] = f
        fd, tmp = tempfile.mkstemp(suffix=self.path.suffix, dir=self.path.parent)
        os.close(fd)
        try:
            if self.path.suffix.lower() == ".gif":
                iio.imwrite(tmp, stack, duration=1000.0 / self.fps, loop=0)
            else:
                iio.imwrite(tmp, stack, fps=self.fps, codec="libx264", macro_block_size=1)
            replace_into(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return self.path
