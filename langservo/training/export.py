"""Finish a run: evaluate on the held-out split and write a self-contained model folder with a model card.

The folder is what ``load_model(DIR)`` (and, for the built-in model, ``load_model(None)``) reads:
config.json, model.safetensors (backbone included), tokenizer files, train_config.json, metrics.json
(``test_miou``, ``test_ciou``, per-kind numbers, training time) and MODEL_CARD.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from langservo.atomic import write_text_atomic
from langservo.data.registry import DatasetSpec, build_dataset, evaluation_options
from langservo.training.config import BUILTIN_MODEL, TrainConfig

MAX_MB = 50.0


def evaluate_split(model: Any, spec: DatasetSpec, split: str, threshold: float = 0.5, limit: int | None = None,
                   progress: bool = False) -> dict[str, Any]:
    """Metrics of ``model`` on ``split`` of the dataset ``spec`` (IoU protocol; sim: with negatives), with
    ``data_sha256`` (the split's fingerprint) where the dataset has one."""
    from langservo.evaluation.runner import DATASET_PROTOCOL, evaluate_dataset, predictor_fn

    options = evaluation_options(spec.name, spec.options)
    if spec.name not in DATASET_PROTOCOL:
        raise ValueError(f"no evaluation protocol for {spec.name!r}")
    dataset = build_dataset(DatasetSpec(spec.name, spec.root, split, 0.0, options, spec.parts), negatives=False)
    was_training = model.training
    model.eval()
    try:
        report = evaluate_dataset(predictor_fn(model, str(model.device), keep_weights=True), spec.name, dataset, split,
                                  threshold=threshold, limit=limit, progress=progress)
    finally:
        model.train(was_training)
    return {**report.metrics, **report.extra}


def evaluation_sets(spec: DatasetSpec) -> list[tuple[str, DatasetSpec]]:
    """(metric prefix, dataset) pairs to evaluate a run trained on ``spec``: the dataset itself, or for a mix
    each distinct part on its own (metrics of different datasets do not average meaningfully). The first
    gets no prefix (its numbers are the model's headline ``test_miou``...); the others are prefixed with
    their folder's name."""
    if spec.name != "mix":
        return [("", spec)]
    out: list[tuple[str, DatasetSpec]] = []
    seen: set[tuple[str, str]] = set()
    for part in spec.parts:
        key = (part.name, part.root)
        if key in seen:  # a part listed twice (to weight it) is evaluated once
            continue
        seen.add(key)
        out.append(("" if not out else f"{Path(part.root).name or part.name}_", part))
    return out


def export_model(model: Any, config: TrainConfig, dest: str | Path, train_info: dict[str, Any],
                 progress: bool = False) -> dict[str, Any]:
    """Evaluate (config.evaluation) and write the model folder ``dest``. Returns metrics.json's content."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, Any] = {}
    ev = config.evaluation
    if ev.split:
        for prefix, spec in evaluation_sets(config.data):
            for split in dict.fromkeys([ev.split, "val"]):
                try:
                    res = evaluate_split(model, spec, split, ev.threshold, ev.limit, progress)
                except (ValueError, FileNotFoundError):  # no such split (e.g. no instances_val.json)
                    if split == ev.split:
                        raise
                    continue
                metrics.update({f"{split}_{prefix}{k}": v for k, v in res.items()})
    metrics.update({f"train_{k}": v for k, v in train_info.items()})
    parent = parent_training(config)
    if parent is not None:  # a fine-tuned model's training time includes the model it started from
        metrics["train_pretrained"] = config.model.pretrained
        metrics["train_stage"] = parent_stage(parent["metrics"]) + 1
        metrics["train_total_elapsed_s"] = (metrics.get("train_elapsed_s", 0.0)
                                            + parent["metrics"].get("train_total_elapsed_s",
                                                                    parent["metrics"].get("train_elapsed_s", 0.0)))
    metrics["evaluation_threshold"] = ev.threshold
    model.save_pretrained(dest, self_contained=True)
    write_text_atomic(dest / "train_config.json", json.dumps(config.to_dict(), indent=2) + "\n")
    size_mb = sum(f.stat().st_size for f in dest.iterdir() if f.is_file()) / 1e6
    metrics["folder_mb"] = round(size_mb, 2)
    if size_mb > MAX_MB:
        raise ValueError(f"exported model folder is {size_mb:.1f} MB, above the {MAX_MB} MB limit")
    write_text_atomic(dest / "metrics.json", json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    if model.config.decoder == "authors":  # the authors' architecture: its own card, plus this training
        card = (dest / "MODEL_CARD.md").read_text() + authors_training_lines(config, metrics)
    else:
        card = model_card(model, config, metrics)
    write_text_atomic(dest / "MODEL_CARD.md", card)
    return metrics


def authors_training_lines(config: TrainConfig, metrics: dict[str, Any]) -> str:
    """The fine-tuning section appended to the card of a model of the authors' architecture."""
    lines = [
        "", "## Fine-tuning (langservo train)", "",
        f"- started from `{config.model.pretrained}`; CLIP frozen, decoder trained",
        f"- data: {_data_line(config.data)}, split `{config.data.split}`",
        f"- {metrics.get('train_step')} steps of {_batch_line(config)}, AdamW lr {config.lr}; final training loss "
        f"{_fmt(metrics, 'train_final_loss', '{:.4f}')}",
        f"- test mIoU {_fmt(metrics, 'test_miou')}, cIoU {_fmt(metrics, 'test_ciou')} "
        f"(threshold {config.evaluation.threshold})",
        "",
    ]
    return "\n".join(lines)


def parent_training(config: TrainConfig) -> dict[str, Any] | None:
    """The exported folder a fine-tuning run started from (``model.pretrained``): its metrics.json and
    train_config.json, or None when the run did not start from such a folder (from scratch, or a hub id)."""
    folder = config.model.pretrained_folder()
    if folder is None:
        return None
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    try:
        train_config = json.loads((folder / "train_config.json").read_text())
    except (OSError, ValueError):
        train_config = {}
    shown = "langservo/segmentation/builtin" if config.model.pretrained == BUILTIN_MODEL else str(folder)
    return {"folder": shown, "metrics": metrics, "config": train_config}


def _fmt(metrics: dict[str, Any], key: str, fmt: str = "{:.3f}") -> str:
    v = metrics.get(key)
    return "-" if v is None else fmt.format(v)


# What each kind of data is, for the card's data line.
_DATA_KINDS: dict[str, str] = {"sim": "simulated referring dataset, split by scene",
                               "coco": "labelled photos, COCO instances", "labelme": "labelled photos, Labelme"}


def _data_line(spec: DatasetSpec) -> str:
    if spec.name != "mix":
        where = f"`{spec.root}`" + (f" with `{spec.options['annotations']}`" if "annotations" in spec.options else "")
        return f"{where} ({_DATA_KINDS.get(spec.name, spec.name)})"
    roots = [p.root for p in spec.parts]
    return "a mix of " + ", ".join(f"`{r}` (x{roots.count(r)})" if roots.count(r) > 1 else f"`{r}`"
                                   for r in dict.fromkeys(roots)) + " (simulated referring datasets, split by scene)"


def _uses_photos(spec: DatasetSpec) -> bool:
    """Whether the data are labelled photos (COCO / Labelme), in part or whole."""
    return spec.name in ("coco", "labelme") or any(_uses_photos(p) for p in spec.parts)


def _batch_line(config: TrainConfig) -> str:
    if config.prompts_per_image > 1:
        return (f"{config.batch_size} images with up to {config.prompts_per_image} phrases each "
                "(one image encoding shared by its phrases)")
    return f"{config.batch_size} samples"


def parent_stage(metrics: dict[str, Any]) -> int:
    """Which training stage an exported folder's metrics are of (1: from scratch or from a hub model)."""
    return int(metrics.get("train_stage", 2 if metrics.get("train_pretrained") else 1))


def _parent_lines(parent: dict[str, Any], metrics: dict[str, Any], k: int) -> list[str]:
    """The model-card lines on stage `k`, the one a fine-tuned model started from."""
    pm, pc = parent["metrics"], parent["config"]
    total = metrics.get("train_total_elapsed_s", 0.0) / 60
    data = pc.get("data")
    data_text = ""
    if isinstance(data, dict):
        try:
            data_text = f" on {_data_line(DatasetSpec.from_dict(data))}"
        except (TypeError, ValueError):
            data_text = ""
    itself = f", itself fine-tuned from `{pm['train_pretrained']}`" if pm.get("train_pretrained") else ""
    return [
        f"- started from `{parent['folder']}` (stage {k}{itself}): {pm.get('train_step')} steps, "
        f"{pm.get('train_samples_seen')} samples, {pm.get('train_elapsed_s', 0.0) / 60:.1f} min{data_text}",
        *[f"- stage {k}: {note}" for note in pc.get("notes", [])],
        f"- {'both' if k == 1 else f'all {k + 1}'} stages together: {total:.1f} min of training",
    ]


def _how_trained(recipe: str | None, settings: str) -> str:
    """The command that trained a stage, or its `settings` file when the config was not read from a file."""
    return f"`langservo train --config {recipe}`" if recipe else f"`langservo train` with the settings in `{settings}`"


def _parent_recipe(parent: dict[str, Any], k: int) -> str:
    """How stages 1 to `k` (the parent's) were trained, for the card's reproduce line."""
    how = _how_trained(parent["config"].get("recipe"), f"{parent['folder']}/train_config.json")
    return f"stage 1 ({how}), then " if k == 1 else f"stages 1 to {k} (the last: {how}), then "


def model_card(model: Any, config: TrainConfig, metrics: dict[str, Any]) -> str:
    """MODEL_CARD.md: what the model is, how and on what it was trained, for how long, its numbers."""
    s = model.parameter_summary()
    cc = model.config.clip_config or {}
    vc, tc = cc.get("vision_config", {}), cc.get("text_config", {})
    minutes = metrics.get("train_elapsed_s", 0.0) / 60
    parent = parent_training(config)
    stage = parent_stage(parent["metrics"]) + 1 if parent else 1
    lines = [
        "# Built-in CLIPU2Net (compact, trained from scratch on simulator data)"
        + (f" - stage {stage}: fine-tuned" if parent else ""),
        "",
        "## What it is",
        "",
        "A CLIPU2Net with the paper's architecture (CLIP-style text and vision transformers, masked multimodal",
        "fusion, U-shaped transformer decoder and mini U2-Net with RSU blocks, outputs [S_fuse, S1..S4]) at a",
        "small width. No pretrained CLIP weights can be downloaded on the machine it was made on, so the whole",
        "model, backbone included, was trained from random initialisation on images rendered by this project's",
        "PyBullet simulator (`langservo datagen`). It knows the simulator's objects and their parts (handles,",
        "blades, heads, doors, drawers) by the catalogue's phrases; "
        + ("this stage fine-tuned it on labelled photos (see Training), but it learnt to see from rendered images, and"
           " it" if _uses_photos(config.data) else "it has never seen a real photograph and")
        + " is not a substitute for the paper's model on real images (load real CLIP weights for that, see README).",
        "",
        *(["## Known limits", "", *[f"- {limit}" for limit in config.known_limits], ""] if config.known_limits else []),
        "## Architecture",
        "",
        f"- input {model.config.image_size} px; vision transformer width {vc.get('hidden_size')}, "
        f"{vc.get('num_hidden_layers')} blocks, patch {vc.get('patch_size')}; text transformer width "
        f"{tc.get('hidden_size')}, {tc.get('num_hidden_layers')} blocks, vocabulary {tc.get('vocab_size')} "
        "(CLIP-format BPE tokenizer built from the phrase corpus)",
        f"- fusion D = {model.config.fusion_dim}, {model.config.fusion_layers} masked-attention layers; RSU channels "
        f"{model.config.rsu_channels} (mid {model.config.rsu_mid}); "
        f"decoder taps blocks {list(model.config.extract_layers)}",
        f"- parameters: {s['trainable_params']:,} in all ({s['head_params']:,} fusion + decoder, "
        f"{s['backbone_params']:,} backbone); folder size {metrics.get('folder_mb')} MB",
        "",
        "## Training",
        "",
        f"- data: {_data_line(config.data)}, split `{config.data.split}`, "
        f"negatives with probability {config.data.negative_prob}",
        f"- {metrics.get('train_step')} steps of {_batch_line(config)} "
        f"({metrics.get('train_samples_seen')} image-phrase samples in all), AdamW lr {config.lr} with "
        f"{config.warmup_steps} warm-up steps and cosine annealing, weight decay {config.weight_decay}, "
        f"{metrics.get('train_precision')} autocast, flips (left/right swapped in phrases) and colour jitter",
        f"- loss: sum over S_fuse and S1..S4 of focal + Dice, weights {list(config.loss.weights)}",
        f"- {'this stage: ' if parent else ''}wall time {minutes:.1f} min on {metrics.get('train_device', 'cpu')} "
        f"({metrics.get('train_hardware', '')}); mean throughput {_fmt(metrics, 'train_images_per_s', '{:.1f}')} "
        "samples/s",
        f"- final training loss {_fmt(metrics, 'train_final_loss', '{:.4f}')}",
        *[f"- {note}" for note in config.notes],
        *(_parent_lines(parent, metrics, stage - 1) if parent else []),
        "- reproduce: `langservo datagen` with the settings in the data folders' index.json, then "
        + (_parent_recipe(parent, stage - 1) if parent else "")
        + f"{_how_trained(config.recipe, 'train_config.json')} (resumable: run it again after an interruption)",
        *([f"- **snapshot**: exported from checkpoint `{Path(metrics['train_snapshot_of']).name}` of a run still in "
           f"progress ({metrics.get('train_step')} of {config.max_steps} steps); the finished run replaces it", ""]
          if metrics.get("train_snapshot_of") else [""]),
        "## Results (held-out simulated test split: new scenes; threshold 0.5)",
        "",
        "| split | mIoU | cIoU | mIoU objects | mIoU parts | part->whole-object IoU | part leak | negative FP |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for prefix, spec in evaluation_sets(config.data):
        for split in ("test", "val"):
            if f"{split}_{prefix}miou" in metrics:
                name = f"{split} (`{spec.root}`)" if config.data.name == "mix" else split
                lines.append(f"| {name} | " + " | ".join(_fmt(metrics, f"{split}_{prefix}{k}") for k in (
                    "miou", "ciou", "miou_object", "miou_part", "part_object_iou", "part_leak", "negative_fp")) + " |")
    if parent is not None:
        lines += ["", f"Stage {stage - 1} (`{parent['folder']}`, its own numbers on its own "
                  "test splits):", "",
                  "| split | mIoU | cIoU | mIoU objects | mIoU parts |", "|---|---:|---:|---:|---:|"]
        pm = parent["metrics"]
        for key in sorted(k for k in pm if k.startswith("test_") and k.endswith("miou")):
            prefix = key[len("test_"):-len("miou")]
            lines.append(f"| test {prefix.rstrip('_') or '(headline)'} | " + " | ".join(
                _fmt(pm, f"test_{prefix}{k}") for k in ("miou", "ciou", "miou_object", "miou_part")) + " |")
    lines += [
        "",
        "mIoU: mean IoU over tasks; cIoU: sum of intersections / sum of unions (PhraseCut protocol). "
        "part->whole-object IoU: IoU of the prediction for a part phrase with the whole object's mask (low = the "
        "part is kept apart from the object); part leak: share of a part prediction that falls on the rest of "
        "the object; negative FP: share of the image marked for phrases naming nothing in the scene.",
        "",
    ]
    prints = [(spec.root, metrics[f"test_{prefix}data_sha256"]) for prefix, spec in evaluation_sets(config.data)
              if f"test_{prefix}data_sha256" in metrics]
    if prints:
        lines += ["Test data fingerprints (SHA-256 of the split's files; `langservo eval` prints the same for the data "
                  "it reads: numbers are comparable only where these match, since another simulator version renders "
                  "other scenes from the same seed):", "",
                  *[f"- `{root}`: `{fp}`" for root, fp in prints], ""]
    return "\n".join(lines)
