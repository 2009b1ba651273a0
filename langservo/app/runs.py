"""A simulated task run for the web page: `langservo servo` in a thread, with progress and cancel.

The run is the CLI's (`pipeline.commands.prepare_servo` + `run_servo`) with the same options;
the page polls `RunJob.progress()` and shows the latest video frame while it runs. Cancelling
makes the next control iteration raise `RunCancelled`, which ends the attempt as any failure does.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from langservo.pixels import REFERENCE_WIDTH

PERCEPTIONS: tuple[str, ...] = ("oracle", "model", "classical")
IMAGE_SIZES: tuple[int, ...] = (128, 224, REFERENCE_WIDTH)


class RunCancelled(Exception):
    """Raised inside the control loop once the page's cancel button was pressed."""


def suite_choices() -> list[str]:
    """'id: task text' for each of the suite's 46 tasks."""
    from langservo.tasktable import load_tasks

    return [f"{r.id}: {r.task_text}" for r in load_tasks()]


def task_text_from(choice: str | None, typed: str | None) -> str:
    """The typed instruction when there is one, else the chosen suite task's text."""
    from langservo.app.core import AppError

    if typed and typed.strip():
        return typed.strip()
    if choice and ":" in choice:
        return choice.split(":", 1)[1].strip()
    raise AppError("no task: pick one of the suite's tasks or type an instruction")


@dataclass(frozen=True)
class RunOptions:
    """The servo command's options the page exposes (the rest are the CLI's defaults)."""

    perception: str = "oracle"
    model: str | None = None
    seed: int = 0
    view: str | None = "top"
    image_size: int = 128

    def __post_init__(self) -> None:
        from langservo.app.core import AppError

        if self.perception not in PERCEPTIONS:
            raise AppError(f"unknown perception {self.perception!r}; choose one of {', '.join(PERCEPTIONS)}")
        if self.image_size not in IMAGE_SIZES:
            raise AppError(f"image size {self.image_size} px is not one of {IMAGE_SIZES}")
        if self.view not in (None, "top", "front"):
            raise AppError(f"unknown start view {self.view!r}; choose top, front or random")

    def args(self) -> SimpleNamespace:
        """The namespace `langservo servo` would parse from these options."""
        return SimpleNamespace(perception=self.perception, model=self.model, dtype="fp32", threads=None,
                               seed=int(self.seed), image_size=self.image_size, view=self.view, planner="rules",
                               llm_model=None, base_url=None, api_key=None, llm_fallback=None,
                               perception_latency=None, async_perception=False)


@dataclass
class RunJob:
    """One run in its own folder; `start()` it, poll `progress()`, `cancel()` it, read `record`."""

    task_text: str
    options: RunOptions
    folder: Path
    record: dict | None = None
    error: str | None = None
    cancelled: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _frame: np.ndarray | None = field(default=None, repr=False)
    _status: str = "starting"
    _lines: list[str] = field(default_factory=list)
    _thread: threading.Thread | None = field(default=None, repr=False)

    def start(self) -> "RunJob":
        self._thread = threading.Thread(target=self._run, name=f"langservo-run-{self.folder.name}", daemon=True)
        self._thread.start()
        return self

    def cancel(self) -> None:
        self.cancelled.set()

    def wait(self, timeout: float | None = None) -> bool:
        """True once the run has ended (finished, failed or cancelled)."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self._thread is not None and not self._thread.is_alive()

    def progress(self) -> tuple[str, np.ndarray | None]:
        """(status lines, latest video frame) for the page."""
        with self._lock:
            return "\n".join([*self._lines, self._status]), self._frame

    def _log(self, line: str) -> None:
        with self._lock:
            self._lines.append(line)

    def _on_frame(self, event: Any, frame: np.ndarray | None) -> None:
        if self.cancelled.is_set():
            raise RunCancelled("cancelled on the page")
        r = event.record
        status = (f"{event.stage} stage: iteration {r.iteration}, "
                  + ("target lost" if r.lost else f"|e| = {r.error_norm:.2f}"))
        with self._lock:
            self._status, self._frame = status, frame

    def _run(self) -> None:
        from langservo.pipeline.commands import prepare_servo, run_servo
        from langservo.pipeline.perception_setup import PerceptionSetupError

        args = self.options.args()
        try:
            prepared = prepare_servo(args, self.task_text)
            self._log("set up: perception ready, scene chosen")
            self.record = run_servo(args, self.task_text, prepared, self.folder, self.folder / "servo.mp4",
                                    on_frame=self._on_frame, log=self._log)
            self._status = "finished"
        except (PerceptionSetupError, ValueError) as exc:
            self.error = f"{exc} (stopped before the robot moved)"
            self._status = "stopped"
        except Exception as exc:  # noqa: BLE001 - shown on the page instead of a silent dead thread
            self.error = f"{type(exc).__name__}: {exc}"
            self._status = "failed"

    def outcome(self) -> str:
        """The outcome with its reason, in words."""
        if self.error is not None:
            return f"**not run**: {self.error}"
        if self.record is None:
            return "running"
        r = self.record
        if "RunCancelled" in (r.get("reason") or ""):
            return f"**cancelled** in the {r.get('failed_stage')} stage"
        verdict = "success" if r["success"] else "failed"
        iters = ", ".join(f"{k} {v} iterations" for k, v in r.get("iterations", {}).items())
        return f"**{verdict}**: {r['reason']} (scene {r['scene']}, {iters}, {r['duration_s']:.1f} s)"
