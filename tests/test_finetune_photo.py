"""Fine-tuning on your own labelled photos: a tiny model trained a few steps on the real ARC 2017 photo (COCO),
backbone frozen, exported, then evaluated with `langservo eval` on the COCO file and the Labelme folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import safetensors.torch
import yaml
from fixtures.arc2017 import arc2017, write_coco, write_labelme
from fixtures.builders import tiny_model

from langservo.cli import main
from langservo.training.config import ModelSpec, load_train_config

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def start(tmp_path_factory):
    """A tiny random model folder whose tokenizer was built on the photo's and the drawn scene's phrases."""
    corpus = ([f"the {n.replace('_', ' ')}" for n in arc2017()["names"]]
              + ["the mug", "the handle of the mug", "the bowl"])
    return tiny_model(tmp_path_factory.mktemp("start"), corpus)[1]


def test_example_config_starts_from_the_builtin_model_with_the_backbone_frozen(tmp_path):
    cfg = load_train_config(ROOT / "configs" / "finetune-coco.yaml")
    assert cfg.data.name == "coco" and "annotations" in cfg.data.options and cfg.data.negative_prob > 0
    assert cfg.model.pretrained == "builtin" and cfg.model.freeze_backbone is True
    from langservo.segmentation.loading import builtin_model_dir

    assert cfg.model.pretrained_folder() == builtin_model_dir()
    with pytest.raises(FileNotFoundError, match=r"model.pretrained: .*nope is not a model folder.*'builtin'"):
        ModelSpec(pretrained=str(tmp_path / "nope")).check_pretrained()
    with pytest.raises(ValueError, match="model.pretrained must be"):
        ModelSpec(pretrained="  ")
    # a missing start folder stops training before the data are read (the data root does not exist either)
    bad = cfg.to_dict() | {"model": {"pretrained": str(tmp_path / "nope")}, "out_dir": str(tmp_path / "run")}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    assert main(["train", "--config", str(path)]) == 2


@pytest.mark.e2e
def test_finetune_on_the_photo_exports_a_model_that_eval_reads(start, tmp_path, capsys):
    images, ann = write_coco(tmp_path / "coco", "polygon")
    cfg = yaml.safe_load((ROOT / "configs" / "finetune-coco.yaml").read_text())
    cfg["data"].update(root=str(images), split="all", options={"annotations": str(ann)})
    cfg["model"]["pretrained"] = str(start)
    cfg.update(evaluation={"split": "all"}, out_dir=str(tmp_path / "run"), export_dir=str(tmp_path / "export"),
               max_steps=3, batch_size=2, micro_batch_size=2, warmup_steps=1, checkpoint_every=3, log_every=1,
               precision="fp32", torch_threads=1, max_minutes=None)
    path = tmp_path / "finetune.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["train", "--config", str(path)]) == 0
    export = tmp_path / "export"
    metrics = json.loads((export / "metrics.json").read_text())
    assert metrics["train_step"] == 3 and metrics["all_tasks"] == 8 and metrics["all_negative_tasks"] == 2
    assert 0.0 <= metrics["all_miou"] <= 1.0
    card = (export / "MODEL_CARD.md").read_text()
    assert (f"`{images}` with `{ann}` (labelled photos, COCO instances)" in card
            and "fine-tuned it on labelled photos" in card)
    # the backbone is frozen: its tensors are those of the start; the decoder learned
    before = safetensors.torch.load_file(str(start / "model.safetensors"))
    after = safetensors.torch.load_file(str(export / "model.safetensors"))
    backbone = [k for k in before if k.startswith("backbone.")]
    assert backbone and all((before[k] == after[k]).all() for k in backbone)
    assert any(not (before[k] == after[k]).all() for k in before if not k.startswith("backbone."))
    assert json.loads((export / "config.json").read_text())["clipu2net"]["freeze_backbone"] is True
    capsys.readouterr()
    # the exported folder is a model folder: eval reads it on the COCO file and on the Labelme folder
    for extra in (["--dataset", "coco", "--root", str(images), "--annotations", str(ann)],
                  ["--dataset", "labelme", "--root", str(write_labelme(tmp_path / "labelme"))]):
        out = tmp_path / f"{extra[1]}.json"
        assert main(["eval", "--model", str(export), *extra, "--json", "--fp32", "--out", str(out)]) == 0
        printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert printed["split"] == "all" and printed["metrics"]["tasks"] == 8
        assert {"miou", "ciou", "miou_object"} <= set(printed["metrics"]) and len(printed["data_sha256"]) == 64
    assert "negative_fp" in printed["metrics"] or extra[1] == "labelme"


def test_eval_cli_on_parts_prints_the_part_metrics(start, tmp_path, capsys):
    from test_data_labelled import BOWL, HANDLE, MUG, _scene

    images, ann = _scene(tmp_path, [MUG, HANDLE, BOWL])
    assert main(["eval", "--model", str(start), "--dataset", "coco", "--root", str(images),
                 "--annotations", str(ann), "--out", str(tmp_path / "e.json"), "--fp32"]) == 0
    text = capsys.readouterr().out
    assert "**Your labelled photos (COCO)**" in text and "| mIoU part | part->obj IoU | part leak | neg FP |" in text
    metrics = json.loads((tmp_path / "e.json").read_text())["metrics"]
    assert metrics["tasks_part"] == 1 and {"part_leak", "part_object_iou", "negative_fp"} <= set(metrics)
    # bad input: a clear message and exit 2 before a model is loaded
    assert main(["eval", "--dataset", "coco", "--root", str(images)]) == 2
    assert "give the annotation file" in capsys.readouterr().err
    assert main(["eval", "--dataset", "sim", "--root", str(images), "--annotations", str(ann)]) == 2
    assert "--annotations, --phrases and --labels are for --dataset coco / labelme" in capsys.readouterr().err
