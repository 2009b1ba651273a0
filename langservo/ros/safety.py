"""The safety rules a velocity-controlled arm expects, independent of ROS.

- `FrameBuffer`: the newest camera frame and when it arrived (monotonic clock).
- `CommandChannel`: the velocity the node's publisher sends at the control rate. It clips every
  command to the limits, and sends zero whenever the newest frame is older than `max_image_age`,
  after a cancel or a fault (camera lost, a malformed image) until the next task clears it.
- `DeadMan`: the robot side: a command older than `timeout` is no command (the arm stops).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

Clock = Callable[[], float]


class RunFault(RuntimeError):
    """Ends a task: the camera is lost, a frame was malformed, or the run was cancelled."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass
class Frame:
    """One camera frame: RGB (H, W, 3) uint8, optional depth (H, W) m, its stamp (s) and arrival."""

    rgb: np.ndarray
    stamp: float
    received: float
    depth: np.ndarray | None = None


class FrameBuffer:
    """The newest frame, with a condition to wait for one that arrived after a given time."""

    def __init__(self, clock: Clock = time.monotonic) -> None:
        self.clock = clock
        self._cond = threading.Condition()
        self._frame: Frame | None = None

    def put(self, frame: Frame) -> None:
        with self._cond:
            self._frame = frame
            self._cond.notify_all()

    def newest(self) -> Frame | None:
        with self._cond:
            return self._frame

    def age(self) -> float:
        """Seconds since the newest frame arrived (inf before the first)."""
        f = self.newest()
        return float("inf") if f is None else self.clock() - f.received

    def wait_after(self, after: float, timeout: float, stamp_after: float = -float("inf")) -> Frame | None:
        """The first frame that arrived at or after `after` and is stamped at or after `stamp_after` (a
        frame taken once the motion stopped, not one still in transit), waiting up to `timeout` s
        (None: none came)."""
        end = time.monotonic() + timeout  # real waiting, whatever clock stamps the arrivals
        with self._cond:
            while self._frame is None or self._frame.received < after or self._frame.stamp < stamp_after:
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._frame


@dataclass
class CommandChannel:
    """What the publisher thread sends each tick; the rules of the module docstring applied here.

    `publish(v)` sends one command (dof,) to the robot; `tick()` is called at the control rate.
    """

    limits: np.ndarray
    frames: FrameBuffer
    publish: Callable[[np.ndarray], None]
    max_image_age: float = 0.5
    log: Callable[[str], None] = print
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)
    _command: np.ndarray = field(init=False, repr=False)
    fault: str | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.limits = np.asarray(self.limits, dtype=float)
        if self.limits.ndim != 1 or not np.all(self.limits > 0):
            raise ValueError(f"velocity limits must be positive, one per axis; got {self.limits}")
        if not self.max_image_age > 0:
            raise ValueError(f"max_image_age must be > 0 s, got {self.max_image_age}")
        self._command = np.zeros(len(self.limits))

    @property
    def dof(self) -> int:
        return len(self.limits)

    def set(self, velocity: np.ndarray) -> np.ndarray:
        """Command `velocity` (clipped to the limits) from the next tick; raises `RunFault` after a fault."""
        v = np.asarray(velocity, dtype=float).reshape(-1)
        if v.shape != (self.dof,):
            raise ValueError(f"velocity must have {self.dof} entries, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"velocity has non-finite entries: {v}")
        v = np.clip(v, -self.limits, self.limits)
        with self._lock:
            if self.fault is not None:
                self._command = np.zeros(self.dof)
                raise RunFault(self.fault)
            self._command = v
            self.publish(v)  # at once, not at the next tick: the motion lasts the time it was asked for
        return v

    def zero(self, fault: str | None = None) -> None:
        """Stop now (publishes zero at once); with `fault`, keep stopping until `clear()`."""
        with self._lock:
            self._command = np.zeros(self.dof)
            if fault is not None and self.fault is None:
                self.fault = fault
                self.log(f"stopping: {fault}")
            self.publish(np.zeros(self.dof))

    def clear(self) -> None:
        """A new task: forget the last fault (the command stays zero)."""
        with self._lock:
            self.fault = None
            self._command = np.zeros(self.dof)

    def check_frames(self) -> None:
        """The camera rule: a moving command with no frame for `max_image_age` s is a lost camera."""
        age = self.frames.age()
        if age > self.max_image_age:
            with self._lock:
                moving = bool(np.any(self._command != 0))
            if moving:
                what = "no camera frame yet" if age == float("inf") else f"no camera frame for {age:.2f} s"
                self.zero(f"camera lost: {what} (max_image_age {self.max_image_age} s)")

    def tick(self) -> np.ndarray:
        """One control-rate tick: apply the camera rule, send the current command; returns it."""
        self.check_frames()
        stale = self.frames.age() > self.max_image_age
        # Publishing under the lock keeps the order of commands: a tick never overtakes a newer set/zero.
        with self._lock:
            v = self._command.copy() if self.fault is None and not stale else np.zeros(self.dof)
            self.publish(v)
        return v


@dataclass
class DeadMan:
    """Robot side: each command counts from its arrival until the next one, for at most `timeout` s;
    then the arm stops. `segments(t0, t1)` gives the commanded motion of a time span piece by piece, so a
    simulator whose loop runs slower than the commands arrive still executes each for its own time."""

    dof: int
    timeout: float = 0.2
    clock: Clock = time.monotonic
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)
    _history: list[tuple[float, np.ndarray]] = field(default_factory=list, init=False, repr=False)
    _catch_up: list[tuple[np.ndarray, float]] = field(default_factory=list, init=False, repr=False)
    _done: float = field(default=-np.inf, init=False, repr=False)  # segments() handed out motion up to here
    tripped: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        if not self.timeout > 0:
            raise ValueError(f"dead-man timeout must be > 0 s, got {self.timeout}")

    def receive(self, velocity: np.ndarray, sent: float | None = None) -> None:
        """A command, sent at `sent` (its header stamp, on `clock`; None: now). Stamps, not arrival times,
        time the motion: a receiver busy elsewhere (a simulator rendering) takes commands late, in bursts."""
        v = np.asarray(velocity, dtype=float).reshape(-1)
        if v.shape != (self.dof,) or not np.all(np.isfinite(v)):
            raise ValueError(f"command must be {self.dof} finite numbers, got {v}")
        t = self.clock() if sent is None or sent <= 0 else min(float(sent), self.clock())
        with self._lock:
            if self._history and t < self._history[-1][0]:
                return  # out of order: an older command than one already taken
            if t < self._done:
                # It arrived after the receiver had already moved past its stamp under the previous
                # command: make up the difference (same displacement, only late).
                prev_t, prev_v = self._history[-1] if self._history else (-np.inf, np.zeros(self.dof))
                old = max(0.0, min(self._done, prev_t + self.timeout) - t)
                new = max(0.0, min(self._done, t + self.timeout) - t)
                span = self._done - t
                if span > 1e-6 and (old > 0 or new > 0):
                    self._catch_up.append(((v * new - prev_v * old) / span, span))
            self._history.append((t, v))

    def segments(self, t0: float, t1: float) -> list[tuple[np.ndarray, float]]:
        """[(velocity, seconds)] commanded over [t0, t1] (zero velocity where no command counts), after
        the make-up motions of commands that arrived late."""
        with self._lock:
            hist = self._history
            pieces_late, self._catch_up = self._catch_up, []
            self._done = max(self._done, t1)
            while len(hist) > 1 and hist[1][0] <= t0:  # keep the last command that arrived before t0
                hist.pop(0)
            pieces: list[tuple[np.ndarray, float]] = []
            seam = t0
            for k, (t, v) in enumerate(hist):
                end = min(t1, t + self.timeout, hist[k + 1][0] if k + 1 < len(hist) else np.inf)
                start = max(t0, t)
                if end <= start:
                    continue
                if pieces and np.array_equal(pieces[-1][0], v) and abs(start - seam) < 1e-9:
                    pieces[-1] = (v, pieces[-1][1] + end - start)  # a repeated command: one motion
                else:
                    pieces.append((v, end - start))
                seam = end
            last_t, last_v = hist[-1] if hist else (-np.inf, np.zeros(self.dof))
            stale = t1 > last_t + self.timeout
            self.tripped = bool(stale and np.any(last_v != 0)) or (self.tripped and stale)
            return pieces_late + pieces
