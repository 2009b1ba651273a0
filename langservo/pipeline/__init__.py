"""langservo.pipeline: the paper's system end to end, its suite runner and its results.

    from langservo.pipeline import run_task, TaskRunConfig, SimTaskEnvironment, PerceptionFactory
    world = make_sim_world(336)
    env = SimTaskEnvironment.reset(world, "pp02", seed=0)
    result = run_task("put the lemon in the bowl", env, PerceptionFactory("oracle").for_env(env))

Modules: `environment` (TaskEnvironment protocol + simulator implementation), `runner` (run_task),
`axes` (per-stage servo axes), `frontends` (perception set-up), `suite` (the 46-target runner),
`scoring` / `results` / `report` (the paper's scoring, the attempt log, the table), `recording` and
`video` (eye-in-hand videos), `commands` (CLI). Exports are loaded lazily so that importing the
package (as the CLI does) pulls in neither torch nor pybullet.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "TaskEnvironment": "langservo.pipeline.environment",
    "SimTaskEnvironment": "langservo.pipeline.environment",
    "PrimitiveOutcome": "langservo.pipeline.environment",
    "make_sim_world": "langservo.pipeline.environment",
    "run_task": "langservo.pipeline.runner",
    "TaskRunConfig": "langservo.pipeline.runner",
    "TaskResult": "langservo.pipeline.runner",
    "StageResult": "langservo.pipeline.runner",
    "StepEvent": "langservo.pipeline.runner",
    "PANDA_SERVO": "langservo.pipeline.runner",
    "AxisSubsetRobot": "langservo.pipeline.axes",
    "stage_axes": "langservo.pipeline.axes",
    "PerceptionFactory": "langservo.pipeline.perception_setup",
    "PerceptionSetupError": "langservo.pipeline.perception_setup",
    "load_predictor": "langservo.pipeline.perception_setup",
    "SuiteConfig": "langservo.pipeline.suite_runner",
    "run_suite": "langservo.pipeline.suite_runner",
    "VideoRecorder": "langservo.pipeline.videofile",
    "overlay_frame": "langservo.pipeline.overlay",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'langservo.pipeline' has no attribute {name!r}")
