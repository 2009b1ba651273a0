"""World, camera geometry, catalogue and ground-truth masks of langservo.sim (small images)."""

from __future__ import annotations

import numpy as np
import pytest

from langservo.sim import SimConfig, SimWorld, catalogue
from langservo.sim.camera import project
from langservo.sim.random_scenes import reset_random_scene
from langservo.sim.views import look_at_object


@pytest.fixture(scope="module")
def world():
    w = SimWorld(SimConfig(image_size=96))
    yield w
    w.close()


def test_observation_shapes_and_types(world):
    world.clear_objects()
    world.add_object("lemon", [0.5, 0.0])
    world.settle()
    assert look_at_object(world, world.find("lemon"), "top", np.random.default_rng(0))
    obs = world.observe()
    assert obs.rgb.shape == (96, 96, 3) and obs.rgb.dtype == np.uint8
    assert obs.depth.shape == (96, 96) and obs.depth.dtype == np.float32
    assert obs.seg.shape == (96, 96) and obs.seg.dtype == np.int32
    assert 0.02 < float(obs.depth.min()) < float(obs.depth.max()) <= 3.0
    with pytest.raises(ValueError, match="min_visible_share"):
        look_at_object(world, world.find("lemon"), "top", np.random.default_rng(0), min_visible_share=1.5)


def test_gripper_point_projects_to_paper_heuristic(world):
    robot = world.robot
    hand = robot.hand_pose()
    g = hand.t + hand.R @ np.asarray(world.camera.grasp_point)
    cam = robot.camera_pose()
    u, v = project((cam.R.T @ (g - cam.t))[None], world.camera)[0]
    assert abs(u - 48.0) < 0.5 and abs(v - 0.8 * 96) < 0.5
    # the fingers are what the camera sees just below that point
    obs = world.observe()
    finger_ids = {robot.body + ((9 + 1) << 24), robot.body + ((10 + 1) << 24)}
    assert np.isin(obs.seg[int(v):, :], list(finger_ids)).any()


def test_mask_matches_named_object_and_depth(world):
    world.clear_objects()
    world.add_object("apple", [0.5, 0.05])
    world.add_object("blue beverage can", [0.5, -0.12])
    world.settle()
    assert look_at_object(world, world.find("apple"), "top", np.random.default_rng(1))
    obs = world.observe()
    apple = world.mask_for("the red apple", obs)
    assert apple.sum() > 10
    assert not (apple & world.mask_for("the blue can", obs)).any()
    # the mask's pixels are where the renderer drew the apple's red
    mean = obs.rgb[apple].mean(axis=0)
    assert mean[0] > 1.5 * mean[1] and mean[0] > 1.5 * mean[2]
    refs = {r.name: r for r in world.referents(obs)}
    assert refs["apple"].kind == "object" and np.array_equal(refs["apple"].mask, apple)


def test_phrase_errors(world):
    world.clear_objects()
    world.add_object("red marker pen", [0.5, 0.1])
    world.add_object("blue marker pen", [0.5, -0.1])
    obs = world.observe()
    with pytest.raises(KeyError, match="unknown phrase"):
        world.mask_for("the flux capacitor", obs)
    with pytest.raises(LookupError, match="ambiguous"):
        world.mask_for("the marker pen", obs)
    with pytest.raises(LookupError, match="nothing in the current scene"):
        world.mask_for("the lemon", obs)
    # an ambiguous phrase is never offered as a referent phrase
    assert all("the marker pen" not in r.phrases for r in world.referents(obs))


def test_part_masks_are_subsets_of_object(world):
    world.clear_objects()
    world.add_object("screwdriver", [0.5, 0.0], yaw=0.3)
    world.settle()
    assert look_at_object(world, world.find("screwdriver"), "top", np.random.default_rng(2))
    obs = world.observe()
    whole = world.mask_for("the screwdriver", obs)
    handle = world.mask_for("the handle of the screwdriver", obs)
    blade = world.mask_for("the blade of the screwdriver", obs)
    assert handle.sum() > 0 and blade.sum() > 0
    assert not (handle & blade).any()
    assert np.array_equal(handle | blade, whole)


def test_random_scene(world):
    rng = np.random.default_rng(3)
    objs = reset_random_scene(world, rng, n_objects=(2, 3), closet_prob=0.0)
    assert 1 <= len(objs) <= 3 and all(o.name != "closet" for o in objs)
    obs = world.observe()
    refs = world.referents(obs)
    assert refs, "the camera looks at one of the objects, so something is visible"
    for r in refs:
        assert r.mask.shape == (96, 96) and r.mask.any()
        assert r.phrase in r.phrases


def test_catalogue_covers_task_table():
    from langservo.tasktable import load_tasks

    phrases = catalogue().all_phrases()
    for row in load_tasks():
        for p in (row.prompt_carried, row.prompt_target):
            if p:
                assert p in phrases, f"{row.id}: {p!r} has no catalogue object"


def test_random_scene_with_closet_parts(world):
    rng = np.random.default_rng(4)
    objs = reset_random_scene(world, rng, n_objects=(1, 1), closet_prob=1.0)
    assert objs[0].name == "closet" and len(objs) <= 2
    seen = {r.name for r in world.referents(world.observe())}
    assert "closet" in seen or seen & {p.name for p in objs[0].spec.parts}
