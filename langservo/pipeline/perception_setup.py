"""Choosing and setting up a perception front-end for a run ("model", "oracle", "classical").

Any of them can run with a segmenter latency (`latency`, seconds of the environment's clock) and/or in the
background with tracking in between (`background`, `perception.background`): in the background with a
latency, the latency is simulated (the environment's `sim_time` and `wait`); in the background without one,
the segmenter runs on a worker thread for real (a real arm, or the simulator at this machine's speed);
a latency without the background is the synchronous loop whose camera waits for its segmenter.

The model is loaded once, before any scene is built, so that an unreadable model folder stops a
run before the robot moves. Oracle and classical perception read ground-truth masks from the
environment of the current attempt (`SimTaskEnvironment.mask`), so they are made per attempt.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from langservo.perception import ModelPerception, OraclePerception, Perception, TrackingPerception
from langservo.perception.background import BackgroundPerception
from langservo.perception.latency import SimulatedLatency, ThreadScheduler, WaitingPerception, check_latency
from langservo.weights.registry import MODELS as NAMED_MODELS, WeightsMissingError, require

PERCEPTION_MODES: tuple[str, ...] = ("model", "oracle", "classical")
DTYPES: tuple[str, ...] = ("bf16", "fp32")


class PerceptionSetupError(RuntimeError):
    """A perception front-end could not be set up (e.g. the model folder is unreadable)."""


def default_threads() -> int:
    """Torch CPU threads for servoing: half the cores, at least 1.

    The servo loop is sequential (physics, render, perception); on a shared machine torch's default
    of one thread per core makes its OpenMP workers spin against other processes.
    """
    import os

    return max(1, (os.cpu_count() or 2) // 2)


def split_threads(cores: int | None = None) -> tuple[int, int]:
    """(model, loop) CPU threads when the model runs in the background: the loop (physics, render, KLT,
    control) is sequential and gets one core, the model the rest (at least one)."""
    import os

    n = max(1, int(cores if cores is not None else (os.cpu_count() or 2)))
    return max(1, n - 1), 1


def set_threads(threads: int | None) -> int:
    """Set torch's intra-op threads (None: `default_threads()`); returns the number set."""
    import torch

    n = default_threads() if threads is None else int(threads)
    if n < 1:
        raise PerceptionSetupError(f"threads must be >= 1, got {n}")
    torch.set_num_threads(n)
    return n


def load_predictor(model_dir: str | Path | None = None, dtype: str = "bf16", device: str = "cpu") -> Any:
    """A `SegmentationPredictor` for `model_dir` (None: the built-in model).

    Raises `PerceptionSetupError` with what was wrong and what to do, for a missing or unreadable
    folder, a missing built-in model, or a checkpoint that does not load.
    """
    check_model_dir(model_dir, dtype)
    import torch

    from langservo.segmentation import SegmentationPredictor, load_model

    try:
        model = load_model(model_dir, device=device)
    except Exception as exc:  # any failure to read weights/config/tokenizer stops the run here
        where = "the built-in model" if model_dir is None else f"model folder {str(model_dir)!r}"
        raise PerceptionSetupError(f"cannot load {where}: {type(exc).__name__}: {exc}") from exc
    return SegmentationPredictor(model, device=device, dtype=torch.bfloat16 if dtype == "bf16" else None)


def check_model_dir(model_dir: str | Path | None, dtype: str = "bf16") -> None:
    """Cheap checks before torch is imported: the dtype name, and that a given folder exists and
    holds a config.json (the built-in model is checked when it loads)."""
    if dtype not in DTYPES:
        raise PerceptionSetupError(f"unknown dtype {dtype!r}; expected one of {', '.join(DTYPES)}")
    if model_dir is not None and str(model_dir) in NAMED_MODELS:  # e.g. "paper": files in the weights cache
        try:
            require(str(model_dir))
        except WeightsMissingError as exc:
            raise PerceptionSetupError(str(exc)) from exc
        return
    if model_dir is not None:
        path = Path(model_dir)
        if not path.is_dir():
            raise PerceptionSetupError(
                f"model folder {str(path)!r} does not exist or is not a folder; pass a CLIPU2Net checkpoint "
                "folder (config.json + model.safetensors) with --model, or leave --model out for the built-in model"
            )
        if not (path / "config.json").is_file():
            raise PerceptionSetupError(
                f"model folder {str(path)!r} holds no config.json; it is not a CLIPU2Net checkpoint "
                "(save one with CLIPU2Net.save_pretrained)"
            )


@dataclass
class PerceptionFactory:
    """Makes the front-end of `mode` for each attempt's environment.

    Call `prepare()` once before the first scene (loads the model for "model").
    """

    mode: str
    model_dir: str | Path | None = None
    dtype: str = "fp32"
    device: str = "cpu"
    threads: int | None = None  # torch CPU threads for the model (None: default_threads())
    latency: float | None = None  # segmenter latency in the environment's seconds (None: none)
    background: bool = False  # segmenter in the background, tracking in between
    predictor: Any = field(default=None, repr=False)
    _worker: ThreadScheduler | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.mode not in PERCEPTION_MODES:
            raise PerceptionSetupError(
                f"unknown perception {self.mode!r}; expected one of {', '.join(PERCEPTION_MODES)}"
            )
        if self.latency is not None:
            try:
                self.latency = check_latency(self.latency)
            except (TypeError, ValueError) as exc:
                raise PerceptionSetupError(f"{exc} (--perception-latency)") from exc
        if self.mode == "classical" and (self.background or self.latency):
            raise PerceptionSetupError(
                "classical perception is a tracker already (annotated once, never re-detected): a segmenter "
                "latency and the background front-end apply to --perception model or oracle"
            )

    def _model_threads(self) -> int | None:
        """Threads for the model: as given, else one core kept for the loop when the model runs on a worker."""
        if self.threads is None and self.background and self.latency is None:
            return split_threads()[0]
        return self.threads

    def prepare(self) -> "PerceptionFactory":
        if self.mode == "model" and self.predictor is None:
            check_model_dir(self.model_dir, self.dtype)
            if self.device == "cpu":
                set_threads(self._model_threads())
            self.predictor = load_predictor(self.model_dir, self.dtype, self.device)
        return self

    def for_env(self, env: Any) -> Perception:
        """Perception for one attempt in `env` (oracle/classical need `env.mask(phrase)`; a latency needs
        `env.wait`, simulated in the background also `env.sim_time`), wrapped as `latency`/`background` say."""
        return self._timed(self._segmenter(env), env)

    def _timed(self, segmenter: Perception, env: Any) -> Perception:
        if not self.background:
            if not self.latency:
                return segmenter
            return WaitingPerception(segmenter, self.latency, self._env_call(env, "wait"))
        if self.latency is None:
            import cv2

            cv2.setNumThreads(split_threads()[1])  # the loop's KLT on the loop's core
            if self._worker is None:
                self._worker = ThreadScheduler()
            return BackgroundPerception(segmenter, self._worker)
        scheduler = SimulatedLatency(self.latency, self._env_call(env, "sim_time"), self._env_call(env, "wait"))
        return BackgroundPerception(segmenter, scheduler)

    def _env_call(self, env: Any, name: str) -> Any:
        call = getattr(env, name, None)
        if call is None:
            raise PerceptionSetupError(
                f"a perception latency needs env.{name}() (the simulator has it); {type(env).__name__} has none: "
                "leave --perception-latency out on a real arm (its segmenter's latency is real)"
            )
        return call

    def _segmenter(self, env: Any) -> Perception:
        if self.mode == "model":
            self.prepare()
            # The environment's optional image_up() lets the model see frames the right way up.
            return ModelPerception(self.predictor, image_up=getattr(env, "image_up", None))
        mask = getattr(env, "mask", None)
        if mask is None:
            raise PerceptionSetupError(
                f"{self.mode} perception needs ground-truth masks (env.mask(phrase)); "
                f"{type(env).__name__} has none - use --perception model with a real arm"
            )
        if self.mode == "oracle":
            return OraclePerception(mask)
        return TrackingPerception(mask)
