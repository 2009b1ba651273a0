"""The web page's logic without the page (langservo.app.core / runs / workspace) and the overview camera."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from langservo.app import core
from langservo.app.runs import RunJob, RunOptions, suite_choices, task_text_from
from langservo.app.samples import samples
from langservo.app.workspace import Workspace
from langservo.geometry import saliency_features


def _disc(h: int, w: int, centre: tuple[float, float], r: float) -> np.ndarray:
    v, u = np.mgrid[:h, :w]
    return (((u - centre[0]) ** 2 + (v - centre[1]) ** 2) <= r * r).astype(np.float32)


def _segmentation() -> core.Segmentation:
    rgb = np.full((96, 128, 3), 120, np.uint8)
    maps = np.stack([_disc(96, 128, (40, 30), 6), _disc(96, 128, (90, 50), 10)])
    return core.Segmentation(rgb, ["the lemon", "the bowl"], maps, [saliency_features(m) for m in maps], 0.5)


def test_uploads_that_are_not_images_or_too_large_are_refused(tmp_path):
    text = tmp_path / "notes.png"
    text.write_text("not a picture")
    with pytest.raises(core.AppError, match="notes.png is not an image this page can read"):
        core.read_image(text)
    big = tmp_path / "big.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (600, 600, 3), dtype=np.uint8)).save(big)
    with pytest.raises(core.AppError, match="more than the 0.5 MB"):
        core.read_image(big, max_mb=0.5)
    wide = tmp_path / "wide.png"
    Image.new("L", (core.MAX_SIDE_PX + 1, 2)).save(wide)
    with pytest.raises(core.AppError, match="up to 4096 px"):
        core.read_image(wide)
    with pytest.raises(core.AppError, match="no image"):
        core.read_image(None)
    assert core.read_image(samples()[0].path).shape == (256, 256, 3)


def test_phrases_and_model_choices(tmp_path):
    assert core.parse_phrases("the lemon\n\n the bowl ;the cup") == ["the lemon", "the bowl", "the cup"]
    with pytest.raises(core.AppError, match="at least one"):
        core.parse_phrases(" \n ")
    with pytest.raises(core.AppError, match="up to 6"):
        core.parse_phrases("\n".join(f"thing {i}" for i in range(7)))
    assert core.model_argument(core.BUILTIN) is None and core.model_argument("") is None
    assert core.model_argument(str(tmp_path)) == str(tmp_path)
    assert core.model_argument(core.PAPER) == core.PAPER  # resolved by load_model (the --model paper hook)
    with pytest.raises(core.AppError, match="neither"):
        core.model_argument(str(tmp_path / "missing"))
    assert core.model_choices()[0] == core.BUILTIN
    with pytest.raises(core.AppError, match="cannot load model"):
        core.predictor_for(str(tmp_path))  # a folder without a checkpoint


def test_constraints_between_the_gripper_or_two_phrases():
    seg = _segmentation()
    image, text = core.constraint_image(seg, "p2p", core.GRIPPER, "the lemon")
    # gripper point (W/2, 4H/5) = (64, 76.8) to the lemon's centroid (40, 30)
    assert "e = [-24.00, -46.80] px" in text and image.shape == seg.rgb.shape
    assert not np.array_equal(image, seg.rgb)
    _, text = core.constraint_image(seg, "p2p", "the lemon", "the bowl")
    assert "(carried)" in text and "e = [+50.00, +20.00] px" in text
    _, text = core.constraint_image(seg, "par", "the lemon", "the bowl")
    assert text.startswith("par from") and "px" not in text
    with pytest.raises(core.AppError, match="two different"):
        core.constraint_image(seg, "p2l", "the bowl", "the bowl")
    with pytest.raises(core.AppError, match="not one of the segmented"):
        core.constraint_image(seg, "p2p", core.GRIPPER, "the cup")


def test_images_and_mask_files(tmp_path):
    seg = _segmentation()
    assert core.saliency_image(seg.maps[0]).shape == (96, 128, 3)
    drawn = core.features_image(seg, 1)
    assert (drawn != seg.rgb).any(axis=2).sum() > 100  # mask tint, line and point
    paths = core.save_masks(seg, tmp_path / "masks")
    assert [p.name for p in paths] == ["mask0_the_lemon.png", "mask1_the_bowl.png"]
    mask = np.asarray(Image.open(paths[1]))
    assert set(np.unique(mask)) == {0, 255} and (mask > 0).sum() == int(seg.mask(1).sum())
    assert "point (90.0, 50.0) px" in core.feature_summary(seg, 1)
    lost = core.Segmentation(seg.rgb, ["x"], np.zeros((1, 96, 128), np.float32),
                             [saliency_features(np.zeros((96, 128)))], 0.5)
    assert "target lost" in core.feature_summary(lost, 0)
    assert "no error value" in core.constraint_image(lost, "p2p", core.GRIPPER, "x")[1]


def test_plans_and_planner_errors():
    plan = core.plan_instruction("put the lemon in the bowl")
    summary = core.plan_summary(plan)
    assert "pick-and-place" in summary and "carried 'the lemon'" in summary and "**primitive**: place" in summary
    with pytest.raises(core.AppError, match="no known verb pattern"):
        core.plan_instruction("juggle three oranges")
    with pytest.raises(core.AppError, match="no instruction"):
        core.plan_instruction("  ")
    with pytest.raises(core.AppError, match="llm planner cannot plan"):
        core.plan_instruction("grasp the apple", "llm", base_url="http://127.0.0.1:9/v1")  # nothing listens there


def test_run_options_and_task_choice(tmp_path):
    assert len(suite_choices()) == 46 and suite_choices()[0] == "rg01: grasp the apple"
    assert task_text_from("pp02: put the lemon in the bowl", "") == "put the lemon in the bowl"
    assert task_text_from("rg01: grasp the apple", " open the drawer ") == "open the drawer"
    with pytest.raises(core.AppError, match="no task"):
        task_text_from(None, "")
    with pytest.raises(core.AppError, match="perception"):
        RunOptions(perception="telepathy")
    with pytest.raises(core.AppError, match="image size"):
        RunOptions(image_size=100)
    args = RunOptions("oracle", None, 3, "front", 224).args()
    assert ((args.perception, args.seed, args.view, args.image_size, args.planner)
            == ("oracle", 3, "front", 224, "rules"))
    job = RunJob("juggle three oranges", RunOptions(), tmp_path).start()
    assert job.wait(120)
    assert "cannot plan" in job.outcome() and "stopped before the robot moved" in job.outcome()


def test_workspace_folders_are_separate_and_pruned(tmp_path):
    ws = Workspace(tmp_path / "root", max_age_s=0.0)
    a = ws.new_folder("segment")
    b = ws.new_folder("segment")
    assert a != b and a.parent == b.parent == ws.root
    (b / "x").write_text("1")
    import os

    os.utime(b, (0, 0))
    ws.new_folder("run")
    assert not b.exists()


@pytest.mark.e2e
def test_overview_shows_the_arm_and_leaves_the_eye_in_hand_view_alone():
    pb = pytest.importorskip("pybullet")
    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world
    from langservo.sim.overview import OverviewCamera, OverviewConfig

    world = make_sim_world(96, 0)
    try:
        env = SimTaskEnvironment.reset(world, "rg01", 0, view="top")
        before = env.camera_image().copy()
        camera = OverviewCamera(world, OverviewConfig(width=120, height=120))
        view = camera.render()
        after = env.camera_image()
        parked = pb.getBasePositionAndOrientation(camera._ghost, physicsClientId=world.client)[0]
    finally:
        world.close()
    assert np.array_equal(before, after)  # the parked ghost arm is never in the eye-in-hand view
    assert view.shape == (120, 120, 3) and parked[2] < -10
    spread = view.max(axis=2).astype(int) - view.min(axis=2)
    assert ((spread < 8) & (view.mean(axis=2) > 90)).sum() > 400  # the white-grey Panda (the background is bluish)


def test_app_command_is_registered_and_checks_its_port(capsys):
    from langservo.cli import build_parser, main

    assert build_parser().parse_args(["app"]).port == 7860
    assert main(["app", "--port", "70000"]) == 2
    err = capsys.readouterr().err
    assert "--port must be 1..65535" in err or "pip install -e '.[app]'" in err
