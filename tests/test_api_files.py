"""API arguments, file modes and dataset paths (issue 21 items 14-16)."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from langservo.planning import Plan, PlanValidationError


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield 0o640
    os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


class _Env:
    """Enough of a TaskEnvironment for the argument checks (they run before anything is called)."""

    robot = None

    def camera_image(self):
        raise AssertionError("not reached")

    grasp = check = camera_image


class _Perception:
    def saliency(self, image, prompts):
        raise AssertionError("not reached")

    def reset(self):
        pass


def test_run_task_raises_at_once_for_unusable_arguments():
    """Item 14: run_task(None, env=None, perception=None) returned a failed result."""
    from langservo.pipeline.runner import run_task

    with pytest.raises(TypeError, match="task must be the task text"):
        run_task(None, env=None, perception=None)
    with pytest.raises(ValueError, match="task is empty"):
        run_task("  ", _Env(), _Perception())
    with pytest.raises(TypeError, match="env must be a TaskEnvironment.*NoneType has no camera_image"):
        run_task("grasp the apple", None, _Perception())
    with pytest.raises(TypeError, match="perception must be a Perception"):
        run_task("grasp the apple", _Env(), None)
    with pytest.raises(TypeError, match="planner must have plan"):
        run_task("grasp the apple", _Env(), _Perception(), planner=object())
    with pytest.raises(TypeError, match="config must be a TaskRunConfig"):
        run_task("grasp the apple", _Env(), _Perception(), config={"fast": True})


def test_a_plan_changed_after_construction_is_refused_when_the_run_starts():
    """`plan.context = "juggle"` ran and reported success."""
    from langservo.pipeline.runner import run_task

    plan = Plan.from_dict({"context": "reach-and-grasp", "prompts": {"target": "the lemon"},
                           "grasp_constraints": ["p2p"]})
    plan.context = "juggle"
    with pytest.raises(PlanValidationError, match="context: unknown context 'juggle'"):
        run_task(plan, _Env(), _Perception())


def test_written_files_get_the_usual_mode_respecting_the_umask(tmp_path, umask_027):
    """Item 15: PNGs, plots and videos came out 0600 (mkstemp's mode), JSON 0644 whatever the umask."""
    from langservo.atomic import write_json_atomic
    from langservo.control import plot_history
    from langservo.control.types import StepRecord
    from langservo.pipeline.videofile import VideoRecorder
    from langservo.pipeline.results import AttemptLog
    from langservo.segmentation.commands import save_png_atomic

    written = [write_json_atomic(tmp_path / "a.json", {"x": 1})]
    save_png_atomic(np.zeros((4, 4), np.uint8), tmp_path / "mask.png")
    written.append(tmp_path / "mask.png")
    rec = VideoRecorder(tmp_path / "v.gif")
    rec.add(np.zeros((8, 8, 3), np.uint8))
    written.append(rec.write())
    z = np.zeros(2)
    history = [StepRecord(iteration=i, error=np.array([1.0 / (i + 1), 0.5]), error_norm=1.0 / (i + 1),
                          jacobian_cond=1.0, q=z, dq=z, command=z, lost=False) for i in range(3)]
    written.append(plot_history(history, tmp_path / "plot.png"))
    AttemptLog.for_folder(tmp_path).append({"task": "rg01", "perception": "oracle", "attempt": 1,
                                            "success": True, "reason": "ok"})
    written.append(tmp_path / "results.jsonl")
    assert {p.name: oct(_mode(p)) for p in written} == {p.name: oct(umask_027) for p in written}


def _fake_dataset(root: Path, shards: list) -> Path:
    from langservo.data.simulated import FORMAT

    root.mkdir(parents=True, exist_ok=True)
    (root / "index.json").write_text(json.dumps({"format": FORMAT, "complete": True, "image_size": 8,
                                                 "splits": {"train": {"shards": shards}}}))
    return root


@pytest.mark.parametrize("name", ["../outside/shard-00000", "/etc/passwd", "train/../../x", "", 7])
def test_shard_names_that_leave_the_dataset_folder_are_refused(tmp_path, name):
    """Item 16: shard names from index.json were joined to the folder unchecked."""
    from langservo.data.simulated import SimulatedReferringDataset

    root = _fake_dataset(tmp_path / "data", [name])
    with pytest.raises(ValueError, match="leaves the dataset folder|must be a list of names"):
        SimulatedReferringDataset(root, "train")


def test_a_shard_reached_through_a_link_out_of_the_folder_is_refused(tmp_path):
    from langservo.data.simulated import SimulatedReferringDataset

    outside = tmp_path / "elsewhere"
    outside.mkdir()
    root = _fake_dataset(tmp_path / "data", ["train/shard-00000"])
    (root / "train").symlink_to(outside)
    with pytest.raises(ValueError, match="leaves the dataset folder"):
        SimulatedReferringDataset(root, "train")
