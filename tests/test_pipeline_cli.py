"""`langservo servo` / `demo` outputs, model-folder errors, and model perception set-up."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from langservo.cli import main
from langservo.pipeline import commands
from langservo.pipeline.perception_setup import PerceptionFactory, PerceptionSetupError, load_predictor


def _no_world(*args, **kwargs):
    raise AssertionError("the simulator (and so the robot) must not start")


@pytest.fixture
def no_sim(monkeypatch):
    import langservo.pipeline.environment as environment

    monkeypatch.setattr(environment, "make_sim_world", _no_world)


def test_missing_model_folder_stops_before_the_robot_moves(tmp_path, capsys, no_sim):
    code = main(["servo", "--task", "grasp the apple", "--perception", "model", "--model", str(tmp_path / "nope"),
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert "does not exist" in err and "stopped before the robot moved" in err
    assert not (tmp_path / "out").exists()


def test_unreadable_model_folder_stops_before_the_robot_moves(tmp_path, capsys, no_sim):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text("{not json", encoding="utf-8")
    code = main(["servo", "--task", "grasp the apple", "--perception", "model", "--model", str(bad)])
    err = capsys.readouterr().err
    assert code == 2 and "cannot load model folder" in err and "stopped before the robot moved" in err


def test_folder_without_config_is_refused(tmp_path):
    with pytest.raises(PerceptionSetupError, match="no config.json"):
        load_predictor(tmp_path)


def test_unknown_perception_mode():
    with pytest.raises(PerceptionSetupError, match="unknown perception"):
        PerceptionFactory("telepathy")


def test_suite_writes_into_the_git_ignored_runs_folder_by_default():
    from langservo.cli import build_parser
    from langservo.pipeline.suite_runner import SuiteConfig

    out = Path(build_parser().parse_args(["suite"]).out)
    assert out == SuiteConfig().out_dir and out.parts[0] == "runs"
    ignored = (Path(__file__).parents[1] / ".gitignore").read_text(encoding="utf-8").split()
    assert "/runs/" in ignored


def test_task_row_for_text_and_plan():
    from langservo.planning import RulePlanner

    assert commands.task_row_for("Put the lemon in the bowl.").id == "pp02"
    assert commands.task_row_for("the drawer handle").id == "po03"
    text = "pick up the lemon and drop it into the bowl"
    plan = RulePlanner().plan(text)
    assert commands.task_row_for(text, plan).id == "pp02"
    with pytest.raises(ValueError, match="no simulated scene"):
        commands.task_row_for("juggle three oranges")


def _tiny_model(folder: Path) -> Path:
    """A random compact CLIPU2Net saved to `folder` (stands in for the built-in model in tests)."""
    from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig
    from langservo.segmentation.tokenizer import build_clip_tokenizer

    tok_dir = folder / "tok"
    tok = build_clip_tokenizer(["the apple", "the lemon", "the bowl", "grasp the apple"], tok_dir, vocab_size=600)
    cfg = CLIPU2NetConfig.compact(image_size=64, vocab_size=len(tok), vision_width=64, vision_layers=2,
                                  text_width=64, text_layers=1, projection_dim=32, tokenizer=str(tok_dir))
    model = CLIPU2Net.random_init(cfg, tokenizer=tok)
    out = folder / "model"
    model.save_pretrained(out)
    return out


def test_model_perception_from_a_checkpoint_folder(tmp_path):
    factory = PerceptionFactory("model", _tiny_model(tmp_path), dtype="fp32").prepare()
    perception = factory.for_env(None)
    maps = perception.saliency(np.zeros((80, 96, 3), np.uint8), ["the apple", "the bowl"])
    assert maps.shape == (2, 80, 96) and maps.dtype == np.float32
    assert float(maps.min()) >= 0.0 and float(maps.max()) <= 1.0


def test_oracle_needs_ground_truth_masks():
    with pytest.raises(PerceptionSetupError, match="ground-truth masks"):
        PerceptionFactory("oracle").for_env(object())


@pytest.mark.e2e
def test_servo_writes_video_plot_and_log(tmp_path, capsys):
    pytest.importorskip("pybullet")
    out = tmp_path / "run"
    code = main(["servo", "--task", "grasp the apple", "--perception", "oracle", "--image-size", "128",
                 "--view", "top", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "[grasp] p2p on the apple: converged" in printed and "success:" in printed
    assert (out / "servo.mp4").stat().st_size > 0
    assert (out / "errors_grasp.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    log = json.loads((out / "servo.json").read_text())
    assert log["success"] is True and log["scene"] == "rg01"
    assert log["stages"][0]["servo"]["converged"] and log["outputs"]["video"].endswith("servo.mp4")


def test_servo_outputs_are_checked_before_the_robot_moves(tmp_path, capsys, no_sim):
    """Issue 21 item 4: `--out existing_file.png` ran the whole task, then failed; `--video x.avi` failed."""
    existing = tmp_path / "existing_file.png"
    existing.write_bytes(b"x")
    base = ["servo", "--task", "grasp the apple", "--perception", "oracle"]
    cases = [(["--out", str(existing)], "is a file, not a folder"),
             (["--out", str(tmp_path / "o"), "--video", str(tmp_path / "x.avi")], "must end in .mp4 or .gif"),
             (["--out", str(existing / "sub")], "cannot create the output folder"),
             (["--out", str(tmp_path / "o"), "--video", str(tmp_path / "o")], "is a folder")]
    (tmp_path / "o").mkdir()
    cases[-1][0][-1] = str(tmp_path / "v.mp4")
    (tmp_path / "v.mp4").mkdir()
    for extra, message in cases:
        assert main(base + extra) == 2
        err = capsys.readouterr().err
        assert message in err and "stopped before the robot moved" in err and "Traceback" not in err


def test_ctrl_c_during_a_stage_leaves_a_valid_log_marked_interrupted(tmp_path, capsys, monkeypatch):
    pytest.importorskip("pybullet")
    import langservo.pipeline.overlay as overlay

    real, calls = overlay.overlay_frame, []

    def overlay_then_interrupt(ev, *rest):
        calls.append(ev.stage)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(ev, *rest)

    monkeypatch.setattr(overlay, "overlay_frame", overlay_then_interrupt)
    out = tmp_path / "run"
    code = main(["servo", "--task", "grasp the apple", "--perception", "oracle", "--image-size", "128",
                 "--view", "top", "--out", str(out)])
    assert code == 130
    assert "interrupted in the grasp stage" in capsys.readouterr().err
    log = json.loads((out / "servo.json").read_text())
    assert log["status"] == "interrupted" and log["failed_stage"] == "grasp" and log["success"] is False
    assert log["stages"][0]["name"] == "grasp" and "interrupted" in log["stages"][0]["note"]
    assert log["outputs"]["video"].endswith("servo.mp4") and (out / "servo.mp4").stat().st_size > 0
