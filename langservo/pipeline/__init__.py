"""langservo.pipeline: the paper's system end to end, its suite runner and its results.

    from langservo.pipeline import run_task, TaskRunConfig, SimTaskEnvironment, PerceptionFactory, make_sim_world
    world = make_sim_world()                     # the paper's 336 px camera
    env = SimTaskEnvironment.reset(world, "pp02", seed=0)
    result = run_task("put the lemon in the bowl", env, PerceptionFactory("oracle").for_env(env))

Modules: `environment` (TaskEnvironment protocol + simulator implementation), `runner` (run_task),
`axes` (per-stage servo axes), `perception_setup` (choosing and setting up a perception front-end),
`suite_runner` (the 46-target runner), `scoring` / `results` / `report` (the paper's scoring, the
attempt log, the table), `overlay` (video frames with the features drawn) and `videofile` (MP4/GIF
writing), `commands` (CLI). The names load on first access (see `langservo.lazy`), so that importing
the package (as the CLI does) pulls in neither torch nor pybullet.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "PrimitiveOutcome": "environment", "SimTaskEnvironment": "environment", "TaskEnvironment": "environment",
    "make_sim_world": "environment",
    "PANDA_SERVO": "runner", "StageResult": "runner", "StepEvent": "runner", "TaskResult": "runner",
    "TaskRunConfig": "runner", "run_task": "runner",
    "AxisSubsetRobot": "axes", "stage_axes": "axes",
    "PerceptionFactory": "perception_setup", "PerceptionSetupError": "perception_setup",
    "load_predictor": "perception_setup",
    "SuiteConfig": "suite_runner", "run_suite": "suite_runner",
    "VideoRecorder": "videofile",
    "overlay_frame": "overlay",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .axes import AxisSubsetRobot, stage_axes
    from .environment import PrimitiveOutcome, SimTaskEnvironment, TaskEnvironment, make_sim_world
    from .overlay import overlay_frame
    from .perception_setup import PerceptionFactory, PerceptionSetupError, load_predictor
    from .runner import PANDA_SERVO, StageResult, StepEvent, TaskResult, TaskRunConfig, run_task
    from .suite_runner import SuiteConfig, run_suite
    from .videofile import VideoRecorder

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
