"""Where a slow segmenter's results come from and when: a background thread, or a latency in simulated time.

A scheduler runs one segmenter job at a time (a call that returns (K, H, W) maps) and hands back its
`ModelResult` once it is ready:

- `ThreadScheduler`: the job runs on a worker thread while the caller goes on; ready when computed (a
  real arm, `bench/servo.py`).
- `SimulatedLatency`: the job runs at once on the caller's thread and its result is released `latency`
  seconds of the caller's `clock` later (the simulator's time). Nothing depends on this machine's speed
  or on thread timing, so a simulated run is deterministic given its seed.

`WaitingPerception` is the synchronous loop with a latency: each frame's maps come after the robot stood
still for `latency` seconds (a camera that waits for its segmenter).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from langservo.perception.base import Perception, check_prompts

Job = Callable[[], np.ndarray]
Clock = Callable[[], float]
Wait = Callable[[float], None]  # let this many seconds pass with the robot standing still
READY_EPS_S = 1e-6  # the simulator's clock advances in physics steps: allow for their rounding


def check_latency(latency: float) -> float:
    """A finite latency >= 0 s, else ValueError saying what to pass."""
    value = float(latency)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"perception latency must be a finite number of seconds >= 0, got {latency!r}")
    return value


@dataclass
class ModelResult:
    """One segmenter result: maps for `prompts` computed on frame `frame` (the front-end's frame counter),
    submitted at `submitted` and ready at `ready` on the scheduler's clock; `compute_s`: wall seconds."""

    frame: int
    prompts: list[str]
    maps: np.ndarray
    submitted: float
    ready: float
    compute_s: float

    @property
    def latency_s(self) -> float:
        return self.ready - self.submitted


def _timed(job: Job) -> tuple[np.ndarray, float]:
    t0 = time.perf_counter()
    maps = np.asarray(job(), dtype=np.float32)
    return maps, time.perf_counter() - t0


class Scheduler(Protocol):
    """Runs one job at a time; `poll` hands a finished result back once."""

    mode: str

    def busy(self) -> bool: ...

    def submit(self, job: Job, frame: int, prompts: Sequence[str]) -> None: ...

    def poll(self) -> ModelResult | None: ...

    def wait(self) -> ModelResult | None: ...

    def cancel(self) -> None: ...

    def now(self) -> float: ...


@dataclass
class SimulatedLatency:
    """Job computed on submission, released `latency` s of `clock` later; `wait` lets the remaining time pass
    through `advance` (the simulator stepping with the robot still)."""

    latency: float
    clock: Clock
    advance: Wait | None = None
    mode: str = field(default="simulated", init=False)
    _pending: ModelResult | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.latency = check_latency(self.latency)

    def now(self) -> float:
        return float(self.clock())

    def busy(self) -> bool:
        return self._pending is not None

    def submit(self, job: Job, frame: int, prompts: Sequence[str]) -> None:
        if self._pending is not None:
            raise RuntimeError("a segmenter job is already pending; poll or wait for it first")
        maps, compute_s = _timed(job)
        t = self.now()
        self._pending = ModelResult(frame, list(prompts), maps, t, t + self.latency, compute_s)

    def poll(self) -> ModelResult | None:
        if self._pending is None or self.now() < self._pending.ready - READY_EPS_S:
            return None
        result, self._pending = self._pending, None
        return result

    def wait(self) -> ModelResult | None:
        if self._pending is None:
            return None
        left = self._pending.ready - self.now()
        if left > READY_EPS_S:
            if self.advance is None:
                raise RuntimeError("SimulatedLatency.wait needs `advance` to let simulated time pass")
            self.advance(left)
        result, self._pending = self._pending, None
        return result

    def cancel(self) -> None:
        self._pending = None


def _lower_priority(nice: int) -> None:
    """Raise this thread's nice value by `nice` (Linux: per thread; torch's OpenMP workers started from it
    inherit it). Elsewhere, or where refused, the thread keeps its priority."""
    if nice <= 0 or not hasattr(os, "setpriority"):
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
    except OSError:
        pass


@dataclass
class ThreadScheduler:
    """Job run on one worker thread; `clock` (default: monotonic wall time) stamps submission and readiness.
    Torch's intra-op threads are process-wide: the caller sets them for the model (`pipeline.perception_setup`).

    nice: the worker runs this much nicer than the control loop, so that where the two share a core the loop
    keeps its rate and the model's latency grows instead (compensated by tracking)."""

    clock: Clock = time.monotonic
    nice: int = 10
    mode: str = field(default="thread", init=False)
    _pool: ThreadPoolExecutor = field(init=False, repr=False)
    _future: Future | None = field(default=None, init=False, repr=False)
    _meta: tuple[int, list[str], float] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0 <= int(self.nice) <= 19:
            raise ValueError(f"ThreadScheduler.nice must be in 0..19, got {self.nice}")
        self._pool = ThreadPoolExecutor(1, "segmenter", initializer=_lower_priority, initargs=(int(self.nice),))

    def now(self) -> float:
        return float(self.clock())

    def busy(self) -> bool:
        return self._future is not None

    def submit(self, job: Job, frame: int, prompts: Sequence[str]) -> None:
        if self._future is not None:
            raise RuntimeError("a segmenter job is already running; poll or wait for it first")
        clock = self.clock

        def run() -> tuple[np.ndarray, float, float]:
            maps, compute_s = _timed(job)
            return maps, compute_s, float(clock())

        self._meta = (frame, list(prompts), self.now())
        self._future = self._pool.submit(run)

    def _take(self) -> ModelResult:
        assert self._future is not None and self._meta is not None
        future, (frame, prompts, submitted) = self._future, self._meta
        self._future, self._meta = None, None
        maps, compute_s, ready = future.result()  # a job's exception is raised here, on the caller's thread
        return ModelResult(frame, prompts, maps, submitted, ready, compute_s)

    def poll(self) -> ModelResult | None:
        if self._future is None or not self._future.done():
            return None
        return self._take()

    def wait(self) -> ModelResult | None:
        return None if self._future is None else self._take()

    def cancel(self) -> None:
        """Forget the running job (it finishes on the worker; its result is dropped)."""
        self._future, self._meta = None, None

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


def segmenter_job(segmenter: Perception | Any, image: np.ndarray, prompts: Sequence[str]) -> Job:
    """The segmenter's work on `image` as a deferred call: its own `job` where it has one (reads what
    needs the environment now), else a copy of the frame and `saliency` later."""
    make = getattr(segmenter, "job", None)
    if callable(make):
        return make(image, prompts)
    frame, phrases = np.array(image, copy=True), list(prompts)
    return lambda: segmenter.saliency(frame, phrases)


@dataclass
class WaitingPerception:
    """The synchronous loop with a segmenter latency: each frame's maps are the segmenter's on that frame,
    returned after `wait(latency)` (the robot stands still while the segmenter works). Logs like
    `BackgroundPerception` (`stage_log`)."""

    segmenter: Any  # Perception
    latency: float
    wait: Wait
    name: str = field(default="", init=False)
    _results: list[dict[str, Any]] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        self.latency = check_latency(self.latency)
        self.name = self.segmenter.name

    def reset(self) -> None:
        self.segmenter.reset()
        self._results.clear()

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        prompts = check_prompts(prompts)
        maps, compute_s = _timed(lambda: self.segmenter.saliency(image, prompts))
        if self.latency > 0:
            self.wait(self.latency)
        self._results.append({"frame": len(self._results), "latency_s": round(self.latency, 4),
                              "compute_s": round(compute_s, 4)})
        return maps

    def stage_log(self) -> dict[str, Any]:
        """What the runner records with the stage: the mode, the latency and each result's timing."""
        return {"mode": "sync-wait", "latency": self.latency, "frames": len(self._results),
                "wait_s": round(self.latency * len(self._results), 3), "results": list(self._results)}
