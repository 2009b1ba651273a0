"""Loss, config, resumable sample stream, training loop with exact resume, CLI + export (tiny model)."""

from __future__ import annotations

import json

import pytest
import safetensors.torch
import torch
import yaml
from fixtures.builders import TINY_COMPACT, make_sim

from langservo.cli import main
from langservo.data.registry import DatasetSpec
from langservo.data.simulated import SimulatedReferringDataset
from langservo.training.config import ModelSpec, TrainConfig, load_train_config
from langservo.hardware import cpu_has_native_bf16
from langservo.training.loop import cosine_lambda, resolve_precision, train
from langservo.training.loss import LossConfig, clipu2net_loss, dice_loss, focal_loss
from langservo.training.stream import SampleStream


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    return make_sim(tmp_path_factory.mktemp("sim"), size=32, n=10)


def tiny_config(root, out, **kw) -> TrainConfig:
    base = dict(data=DatasetSpec(name="sim", root=str(root), negative_prob=0.2),
                model=ModelSpec(compact=dict(TINY_COMPACT), build_tokenizer=True, tokenizer_vocab_size=600),
                out_dir=str(out), max_steps=4, batch_size=4, micro_batch_size=2, checkpoint_every=2,
                log_every=1, progress=False, precision="fp32", torch_threads=1)
    base.update(kw)
    return TrainConfig(**base)


# --- loss -----------------------------------------------------------------------------------------

def test_loss_prefers_the_right_answer_and_sums_five_outputs():
    target = torch.zeros(2, 1, 8, 8)
    target[:, :, 2:6, 2:6] = 1
    good = (target * 20 - 10).repeat(1, 5, 1, 1)
    bad = -good
    lg, lb = clipu2net_loss(good, target), clipu2net_loss(bad, target)
    assert lg.total < 0.05 < lb.total
    assert set(lg.parts) == {"fuse", "side1", "side2", "side3", "side4"}
    only_fuse = clipu2net_loss(bad, target, LossConfig(weights=(1, 0, 0, 0, 0)))
    assert torch.isclose(only_fuse.total * 5, lb.total, rtol=1e-5)
    # focal + dice per output
    manual = focal_loss(bad[:, :1], target) + dice_loss(bad[:, :1], target)
    assert torch.isclose(only_fuse.total, manual)
    with pytest.raises(ValueError):
        clipu2net_loss(good[:, :4], target)
    with pytest.raises(ValueError):
        LossConfig(weights=(1, 1))


def test_dice_of_empty_target_and_empty_prediction_is_zero():
    t = torch.zeros(1, 1, 4, 4)
    assert dice_loss(torch.full_like(t, -30.0), t) < 1e-6


def test_cosine_schedule():
    f = cosine_lambda(100, 10, 0.1)
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0)
    assert f(10) == pytest.approx(1.0) and f(100) == pytest.approx(0.1)
    assert f(55) == pytest.approx(0.55)


def test_auto_precision_is_bf16_only_on_cpus_that_multiply_bf16_in_hardware():
    cpu = torch.device("cpu")
    avx2_only = {"architecture": "x86_64", "avx2": True, "avx512_bf16": False, "amx_bf16": False}
    assert resolve_precision("auto", cpu, avx2_only) == "fp32"
    assert resolve_precision("auto", cpu, {**avx2_only, "amx_bf16": True}) == "bf16"
    assert resolve_precision("auto", cpu, {**avx2_only, "avx512_bf16": True}) == "bf16"
    assert resolve_precision("auto", cpu, {"architecture": "arm64", "bf16": True}) == "bf16"
    assert resolve_precision("bf16", cpu, avx2_only) == "bf16"  # asked for explicitly: kept
    assert resolve_precision("fp32", cpu, {"amx_bf16": True}) == "fp32"
    assert isinstance(cpu_has_native_bf16(), bool)  # this machine's own answer


# --- config -------------------------------------------------------------------------------------------

def test_config_yaml_and_errors(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"data": {"name": "sim", "root": "x"}, "max_steps": 7,
                                 "loss": {"weights": [1, 1, 1, 1, 2]}, "model": {"compact": {"image_size": 64}}}))
    cfg = load_train_config(p)
    assert cfg.max_steps == 7 and cfg.loss.weights[-1] == 2.0 and cfg.lr == 5e-4 and cfg.batch_size == 64
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))).to_dict() == cfg.to_dict()
    j = tmp_path / "c.json"
    j.write_text(json.dumps({"max_steps": 3}))
    assert load_train_config(j).max_steps == 3
    p.write_text("max_stepz: 3\n")
    with pytest.raises(ValueError, match="max_stepz"):
        load_train_config(p)
    with pytest.raises(ValueError, match="only one"):
        ModelSpec(pretrained="a", compact={})
    assert TrainConfig(batch_size=64, micro_batch_size=16).accumulation(2) == 2
    with pytest.raises(ValueError):
        TrainConfig(batch_size=10, micro_batch_size=4).accumulation(1)


# --- data stream ------------------------------------------------------------------------------------

def _take(stream, n):
    it = iter(stream)
    return [next(it) for _ in range(n)]


def test_stream_resume_and_ranks():
    full = [k for b in _take(SampleStream(7, 2, seed=3), 10) for k in b]
    resumed = [k for b in _take(SampleStream(7, 2, seed=3, start=6), 7) for k in b]
    assert resumed == full[6:20]
    assert sorted(i for e, i in full[:7]) == list(range(7)) and {e for e, _ in full[:7]} == {0}
    r0 = [k for b in _take(SampleStream(7, 2, seed=3, rank=0, world_size=2), 3) for k in b]
    r1 = [k for b in _take(SampleStream(7, 2, seed=3, rank=1, world_size=2), 3) for k in b]
    assert r0 == full[0:12:2] and r1 == full[1:12:2]


# --- loop ---------------------------------------------------------------------------------------------

def _weights(folder):
    return safetensors.torch.load_file(str(folder / "model.safetensors"))


def test_resume_is_exact(sim_root, tmp_path):
    out = tmp_path / "run"
    straight = train(tiny_config(sim_root, out))
    assert straight.step == 4 and len(straight.losses) == 4
    ckpts = out / "checkpoints"
    assert sorted(p.name for p in ckpts.glob("step-*")) == ["step-0000002", "step-0000004"]  # keep_checkpoints=2
    final = _weights(ckpts / "step-0000004")
    # Simulate an interruption right after the step-2 checkpoint: drop step 4, point `latest` back.
    import shutil

    shutil.rmtree(ckpts / "step-0000004")
    (ckpts / "latest").write_text("step-0000002\n")
    resumed = train(tiny_config(sim_root, out))
    assert resumed.step == 4 and [s for s, _ in resumed.losses] == [3, 4]
    assert resumed.losses[-1][1] == pytest.approx(straight.losses[-1][1], rel=1e-5)
    again = _weights(ckpts / "step-0000004")
    assert final.keys() == again.keys()
    for k in final:
        assert torch.allclose(final[k], again[k], atol=1e-6), k
    done = train(tiny_config(sim_root, out))  # a finished run does not train again
    assert done.step == 4 and done.losses == []


def test_grouped_view_keeps_each_image_with_its_own_tasks(sim_root):
    from langservo.data.registry import build_dataset
    from langservo.data.transforms import ReferringTransform, TransformConfig, collate_groups
    from langservo.training.stream import GroupedTrainingView

    ds = build_dataset(DatasetSpec(name="sim", root=str(sim_root), negative_prob=0.0))
    groups = ds.image_groups()
    assert sum(len(g) for g in groups) == len(ds) and max(len(g) for g in groups) == 3
    view = GroupedTrainingView(ds, groups, ReferringTransform(TransformConfig(image_size=32, flip_prob=0.5)),
                               seed=1, prompts_per_image=2)
    items = [view[(0, g)] for g in range(len(groups))]
    assert [it["phrases"] for it in items] == [view[(0, g)]["phrases"] for g in range(len(groups))]  # replayable
    for g, it in zip(groups, items):
        assert len(it["phrases"]) == min(2, len(g)) and it["masks"].shape[1:] == (1, 32, 32)
        # every task's mask lies on its own image's objects (the fixture's background is one grey, as in
        # the corner pixel), so masks were flipped together with their image
        px = it["pixel_values"]
        fg = (px - px[:, :1, :1]).abs().sum(0) > 1e-3
        for m in it["masks"]:
            assert (m[0] > 0.5).sum() > 0 and ((m[0] > 0.5) & ~fg).sum() == 0
    batch = collate_groups(items[:3])
    n = sum(len(it["phrases"]) for it in items[:3])
    assert batch["pixel_values"].shape == (3, 3, 32, 32) and batch["mask"].shape == (n, 1, 32, 32)
    assert batch["image_index"].tolist() == [i for i, it in enumerate(items[:3]) for _ in it["phrases"]]
    with pytest.raises(ValueError, match="prompts_per_image"):
        TrainConfig(prompts_per_image=0)


def test_grouped_training_counts_tasks_and_resumes_exactly(sim_root, tmp_path):
    out = tmp_path / "grouped"
    kw = dict(prompts_per_image=3, batch_size=2, micro_batch_size=1)
    straight = train(tiny_config(sim_root, out, **kw))
    assert straight.step == 4 and straight.samples_seen > 4 * 2  # more tasks than images per step
    ckpts = out / "checkpoints"
    final = _weights(ckpts / "step-0000004")
    import shutil

    shutil.rmtree(ckpts / "step-0000004")
    (ckpts / "latest").write_text("step-0000002\n")
    resumed = train(tiny_config(sim_root, out, **kw))
    assert resumed.step == 4 and resumed.samples_seen == straight.samples_seen
    assert resumed.losses[-1][1] == pytest.approx(straight.losses[-1][1], rel=1e-5)
    again = _weights(ckpts / "step-0000004")
    for k in final:
        assert torch.allclose(final[k], again[k], atol=1e-6), k


def test_time_limit_checkpoints_and_stops(sim_root, tmp_path):
    res = train(tiny_config(sim_root, tmp_path / "t", max_steps=50, max_minutes=0.0))
    assert res.stopped_early and res.step == 1
    assert (tmp_path / "t" / "checkpoints" / "latest").read_text().strip() == "step-0000001"


@pytest.mark.e2e
def test_cli_train_exports_a_loadable_model(sim_root, tmp_path):
    cfg = tiny_config(sim_root, tmp_path / "run", max_steps=2, export_dir=str(tmp_path / "export"))
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg.to_dict()))
    assert main(["train", "--config", str(path)]) == 0
    exp = tmp_path / "export"
    metrics = json.loads((exp / "metrics.json").read_text())
    assert {"test_miou", "test_ciou", "test_miou_part", "test_part_object_iou", "train_step"} <= set(metrics)
    assert metrics["train_step"] == 2 and 0.0 <= metrics["test_miou"] <= 1.0
    assert "trained from scratch" in (exp / "MODEL_CARD.md").read_text()
    from langservo.segmentation import load_model

    model = load_model(exp)
    assert model.config.image_size == 32 and len(model.tokenize(["the red box"])["input_ids"][0]) > 2
    assert main(["train", "--config", str(tmp_path / "missing.yaml")]) == 2
    # a snapshot of the newest checkpoint, without training
    assert main(["train", "--config", str(path), "--export-only", "--export-dir", str(tmp_path / "snap")]) == 0
    snap = json.loads((tmp_path / "snap" / "metrics.json").read_text())
    assert snap["train_step"] == 2 and snap["train_snapshot_of"].endswith("step-0000002")
    assert "snapshot" in (tmp_path / "snap" / "MODEL_CARD.md").read_text()
    # stage 2: fine-tune the exported folder; the card and metrics carry the first stage along
    stage2 = cfg.to_dict() | {"model": {"pretrained": str(exp)}, "out_dir": str(tmp_path / "run2"),
                              "export_dir": str(tmp_path / "export2"), "max_steps": 1, "notes": []}
    path2 = tmp_path / "stage2.yaml"
    path2.write_text(yaml.safe_dump(stage2))
    assert main(["train", "--config", str(path2)]) == 0
    m2 = json.loads((tmp_path / "export2" / "metrics.json").read_text())
    assert m2["train_pretrained"] == str(exp)
    assert m2["train_total_elapsed_s"] == pytest.approx(m2["train_elapsed_s"] + metrics["train_elapsed_s"])
    card2 = (tmp_path / "export2" / "MODEL_CARD.md").read_text()
    assert "stage 2: fine-tuned" in card2 and f"started from `{exp}` (stage 1): 2 steps" in card2
    assert f"stage 1 (`langservo train --config {path}`), then `langservo train --config {path2}`" in card2
    # a third stage names the second, and the second's own start
    stage3 = stage2 | {"model": {"pretrained": str(tmp_path / "export2")}, "out_dir": str(tmp_path / "run3"),
                       "export_dir": str(tmp_path / "export3")}
    path3 = tmp_path / "stage3.yaml"
    path3.write_text(yaml.safe_dump(stage3))
    assert main(["train", "--config", str(path3)]) == 0
    m3 = json.loads((tmp_path / "export3" / "metrics.json").read_text())
    assert m3["train_stage"] == 3 and m2["train_stage"] == 2
    assert m3["train_total_elapsed_s"] == pytest.approx(m3["train_elapsed_s"] + m2["train_total_elapsed_s"])
    card3 = (tmp_path / "export3" / "MODEL_CARD.md").read_text()
    assert "stage 3: fine-tuned" in card3 and f"(stage 2, itself fine-tuned from `{exp}`)" in card3
    assert "all 3 stages together" in card3 and f"stages 1 to 2 (the last: `langservo train --config {path2}`)" in card3


def test_export_of_a_mix_evaluates_each_part_and_repeats_notes(sim_root, tmp_path):
    from langservo.training.export import evaluation_sets, export_model

    other = make_sim(tmp_path / "held", size=32, n=10)
    part_a = DatasetSpec(name="sim", root=str(sim_root))
    part_b = DatasetSpec(name="sim", root=str(other))
    mix = DatasetSpec(name="mix", parts=[part_a, part_b, part_b], negative_prob=0.2)
    assert [p for p, _ in evaluation_sets(mix)] == ["", "held_"]  # the repeated part is evaluated once
    cfg = tiny_config(sim_root, tmp_path / "run", data=mix, max_steps=1, notes=["resumed once with a longer schedule"],
                      known_limits=["misses the red box when it is upside down"])
    res = train(cfg)
    metrics = export_model(res.model, cfg, tmp_path / "export", {"step": res.step})
    assert {"test_miou", "test_held_miou", "val_miou", "val_held_miou"} <= set(metrics)
    held_fp = SimulatedReferringDataset(other, "test").fingerprint()
    assert metrics["test_held_data_sha256"] == held_fp
    assert metrics["test_data_sha256"] == SimulatedReferringDataset(sim_root, "test").fingerprint()
    card = (tmp_path / "export" / "MODEL_CARD.md").read_text()
    assert f"- `{other}`: `{held_fp}`" in card
    assert f"`{other}` (x2)" in card and "resumed once with a longer schedule" in card
    assert "## Known limits\n\n- misses the red box when it is upside down\n" in card
