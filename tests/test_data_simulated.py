"""`langservo datagen`: simulator scenes -> shards + index; deterministic, resumable, split by scene."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from langservo.cli import main
from langservo.data.simulated import DatagenConfig, SimulatedReferringDataset, generate


def test_split_ranges_cover_scenes_once():
    cfg = DatagenConfig(n=23, shard_size=4)
    r = cfg.split_ranges()
    assert r == {"train": (0, 18), "val": (18, 20), "test": (20, 23)}
    scenes = [s for _, _, a, b in cfg.shards() for s in range(a, b)]
    assert scenes == list(range(23))
    with pytest.raises(ValueError):
        DatagenConfig(fractions=(0.5, 0.5, 0.5))


@pytest.mark.e2e
def test_datagen_resumes_and_reads_back(tmp_path, capsys):
    out = tmp_path / "sim"
    args = ["datagen", "--out", str(out), "--n", "5", "--image-size", "48", "--shard-size", "2",
            "--fractions", "0.6,0.2,0.2", "--no-progress", "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["splits"]["train"]["images"] == 3 and summary["splits"]["test"]["images"] == 1
    index = json.loads((out / "index.json").read_text())
    assert index["complete"] and index["image_size"] == 48 and len(index["vocabulary"]) > 50
    shard = out / "train" / "shard-00001.npz"
    before = np.load(shard)["rgb"].copy()
    first = (out / "train" / "shard-00000.json").stat().st_mtime_ns
    (out / "train" / "shard-00001.json").unlink()  # an interrupted run: this shard was not finished
    assert main(args) == 0
    assert (out / "train" / "shard-00000.json").stat().st_mtime_ns == first  # finished shard skipped
    assert np.array_equal(np.load(shard)["rgb"], before)  # re-rendered identically
    ds = SimulatedReferringDataset(out, "train")
    kinds = {ds[i].kind for i in range(len(ds))}
    assert "object" in kinds
    s = ds[0]
    assert s.image.shape == (48, 48, 3) and s.mask.any() and s.phrase.startswith("the ")
    rec = ds.record(0)
    assert all(n not in rec["scene_phrases"] for n in rec["negatives"])
    # the fingerprint follows the content, not the time of writing (the re-rendered shard above)
    fp = ds.fingerprint()
    assert len(fp) == 64 and fp == SimulatedReferringDataset(out, "train", include_negatives=True).fingerprint()
    assert fp != SimulatedReferringDataset(out, "test").fingerprint()
    test_scenes = {SimulatedReferringDataset(out, "test")[0].meta["scene"]}
    assert test_scenes.isdisjoint({ds[i].meta["scene"] for i in range(len(ds))})
    main(["datagen", "--out", str(tmp_path / "again"), *args[3:]])  # the same data written again, later
    assert SimulatedReferringDataset(tmp_path / "again", "train").fingerprint() == fp
    with pytest.raises(ValueError, match="other settings"):
        generate(out, DatagenConfig(n=5, image_size=64, shard_size=2, fractions=(0.6, 0.2, 0.2)), progress=False)


@pytest.mark.e2e
def test_held_scenes_show_the_carried_object_in_the_hand_and_its_container():
    from langservo.data.simulated import catalogue_vocabulary, render_scene
    from langservo.sim.config import SimConfig
    from langservo.sim.world import SimWorld

    cfg = DatagenConfig(n=4, image_size=64, held_fraction=1.0)
    with SimWorld(SimConfig(image_size=64, seed=0)) as world:
        _, masks, rec = render_scene(world, 2, cfg, catalogue_vocabulary(), ["pp02"], ["pp02"])
        assert rec["task"] == "pp02" and rec["held"] and world.robot.holding() is not None
    phrases = {p for r in rec["referents"] for p in r["phrases"]}
    assert {"the lemon", "the bowl"} <= phrases
    lemon = next(masks[r["mask"]] for r in rec["referents"] if "the lemon" in r["phrases"])
    assert lemon[32:].sum() > lemon[:32].sum()  # held below the image centre, in front of the fingers
    with pytest.raises(ValueError, match="held_fraction"):
        DatagenConfig(held_fraction=1.5)


@pytest.mark.e2e
def test_approach_views_bring_the_grasp_target_to_the_gripper_point():
    from langservo.data.simulated import catalogue_vocabulary, render_scene
    from langservo.sim.config import SimConfig
    from langservo.sim.world import SimWorld

    start_cfg = DatagenConfig(n=4, image_size=64, task_fraction=1.0)
    near_cfg = dataclasses.replace(start_cfg, approach_fraction=1.0)
    vocab = catalogue_vocabulary()
    gripper = np.array([0.5 * 64, 0.8 * 64])  # the camera's gripper pixel (u, v)

    def offset(rec, masks):
        apple = next(masks[r["mask"]] for r in rec["referents"] if r["name"] == "apple")
        v, u = np.nonzero(apple)
        return float(np.hypot(u.mean() - gripper[0], v.mean() - gripper[1]))

    with SimWorld(SimConfig(image_size=64, seed=0)) as world:
        for scene in range(2):
            _, m0, r0 = render_scene(world, scene, start_cfg, vocab, ["rg01"])
            _, m1, r1 = render_scene(world, scene, near_cfg, vocab, ["rg01"])
            assert "approach" not in r0 and 0.4 <= r1["approach"] <= 1.0
            assert offset(r1, m1) < offset(r0, m0)  # the same layout, seen nearer the goal
    with pytest.raises(ValueError, match="approach_fraction"):
        DatagenConfig(approach_fraction=-0.1)


@pytest.mark.e2e
def test_datagen_can_lay_out_chosen_suite_rows_only(tmp_path):
    out = tmp_path / "rows"
    cfg = DatagenConfig(n=3, image_size=32, shard_size=3, fractions=(1.0, 0.0, 0.0), task_fraction=1.0,
                        tasks=("rg01", "po01"))
    generate(out, cfg, progress=False)
    records = json.loads((out / "train" / "shard-00000.json").read_text())["images"]
    assert {r["task"] for r in records} <= {"rg01", "po01"} and len(records) == 3
    assert json.loads((out / "index.json").read_text())["config"]["tasks"] == ["rg01", "po01"]
    generate(out, cfg, progress=False)  # the same settings resume (the list read back equals the tuple)
    with pytest.raises(ValueError, match="suite row ids"):
        DatagenConfig(tasks=("rg01", "zz99"))


def test_datagen_can_draw_scenes_from_chosen_objects(tmp_path):
    pool = ("fork", "spoon", "butter knife", "plate")
    cfg = DatagenConfig(n=6, image_size=32, shard_size=6, fractions=(1.0, 0.0, 0.0), task_fraction=0.5,
                        tasks=("rg25",), objects=pool, task_distractors=(1, 2))
    generate(tmp_path / "pool", cfg, progress=False)
    records = json.loads((tmp_path / "pool" / "train" / "shard-00000.json").read_text())["images"]
    names = {x["name"] for r in records for x in r["referents"] if x["kind"] == "object"}
    assert names and names <= set(pool)
    config = json.loads((tmp_path / "pool" / "index.json").read_text())["config"]
    assert config["objects"] == list(pool) and config["task_distractors"] == [1, 2]
    generate(tmp_path / "pool", cfg, progress=False)  # resumes with the same settings
    with pytest.raises(ValueError, match="catalogue object names.*'forkk'"):
        DatagenConfig(objects=("fork", "forkk"))
    with pytest.raises(ValueError, match="task_distractors"):
        DatagenConfig(task_distractors=(3, 1))


def test_datagen_can_paint_the_table_a_random_colour(tmp_path):
    cfg = DatagenConfig(n=3, image_size=32, shard_size=3, fractions=(1.0, 0.0, 0.0), table_color_fraction=1.0)
    generate(tmp_path / "tc", cfg, progress=False)
    records = json.loads((tmp_path / "tc" / "train" / "shard-00000.json").read_text())["images"]
    rgb = np.load(tmp_path / "tc" / "train" / "shard-00000.npz")["rgb"]
    colours = [r["table_color"] for r in records]
    assert len({tuple(c) for c in colours}) == 3 and all(0.1 <= x <= 1.0 for c in colours for x in c)
    for image, c in zip(rgb, colours):  # the table top (most of a frame) drawn in that colour
        lit = np.clip(np.array(c) * 255 * 0.92, 0, 255).astype(np.uint8)
        assert (np.abs(image.astype(int) - lit).max(axis=-1) <= 1).mean() > 0.2
    plain = DatagenConfig(n=3, image_size=32, shard_size=3, fractions=(1.0, 0.0, 0.0))
    generate(tmp_path / "plain", plain, progress=False)
    assert not any("table_color" in r for r in
                   json.loads((tmp_path / "plain" / "train" / "shard-00000.json").read_text())["images"])
    with pytest.raises(ValueError, match="table_color_fraction"):
        DatagenConfig(table_color_fraction=1.5)


def test_datasets_made_before_held_fraction_still_resume(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    cfg = DatagenConfig(n=1, image_size=16, shard_size=1, fractions=(1.0, 0.0, 0.0))
    old = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "held_fraction"}
    old["fractions"], old["n_objects"] = list(cfg.fractions), list(cfg.n_objects)
    (out / "index.json").write_text(json.dumps({"format": "langservo.simrefer/1", "config": old, "complete": False}))
    (out / "train").mkdir()
    # the only shard counts as finished, so nothing renders
    (out / "train" / "shard-00000.json").write_text(json.dumps({"images": []}))
    generate(out, cfg, progress=False)  # no "other settings" refusal
    with pytest.raises(ValueError, match="other settings"):
        generate(out, DatagenConfig(n=1, image_size=16, shard_size=1, fractions=(1.0, 0.0, 0.0), held_fraction=0.5),
                 progress=False)
