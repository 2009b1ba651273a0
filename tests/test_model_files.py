"""Model weights, model and training configs, and `segment`'s argument checks (issue 21 items 11-13)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    from fixtures.builders import tiny_model

    return tiny_model(tmp_path_factory.mktemp("model_files"), ["the yellow lemon", "the red mug"])[1]


def _copy(checkpoint: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(checkpoint, dest)
    return dest


def _segment(tmp_path, model, capsys, *extra):
    import numpy as np
    from PIL import Image

    from langservo.cli import main

    image = tmp_path / "scene.png"
    Image.fromarray(np.zeros((24, 40, 3), np.uint8)).save(image)
    code = main(["segment", str(image), "--prompt", "the lemon", "--model", str(model), "--out",
                 str(tmp_path / "out"), *extra])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("damage", ["truncated", "random"])
def test_a_damaged_weights_file_is_a_clear_error_naming_it(checkpoint, tmp_path, capsys, damage):
    """Item 11: a truncated or random-byte model.safetensors gave a SafetensorError traceback."""
    model = _copy(checkpoint, tmp_path / "ck")
    weights = model / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2] if damage == "truncated" else os.urandom(4096))
    code, err = _segment(tmp_path, model, capsys)
    assert code == 2 and f"cannot read weights file {weights}" in err and "Traceback" not in err


def test_non_finite_weights_are_refused(checkpoint, tmp_path, capsys):
    """NaN weights loaded and gave 'mean saliency nan'."""
    from safetensors.torch import load_file, save_file

    model = _copy(checkpoint, tmp_path / "ck")
    weights = model / "model.safetensors"
    tensors = load_file(str(weights))
    name = next(k for k, t in tensors.items() if t.is_floating_point())
    tensors[name].view(-1)[0] = float("nan")
    save_file(tensors, str(weights))
    code, err = _segment(tmp_path, model, capsys)
    assert code == 2 and "non-finite values (NaN or inf)" in err and name in err


@pytest.mark.parametrize("field, value, message", [
    ("image_size", 0, "image_size must be > 0, got 0"),
    ("image_size", -16, "image_size must be > 0, got -16"),
    ("image_size", "big", "image_size must be a whole number, got 'big'"),
    ("image_mean", [0.5, 0.5], "image_mean must be 3 numbers, got [0.5, 0.5]"),
    ("variant", "huge", "choose one of ['bare', 'full'"),
])
def test_config_json_fields_are_validated_naming_field_and_allowed_values(checkpoint, tmp_path, capsys, field,
                                                                           value, message):
    """Item 12: image_size 0/-16/"big" or a two-value image_mean gave tracebacks or unclear messages."""
    model = _copy(checkpoint, tmp_path / "ck")
    config = json.loads((model / "config.json").read_text())
    config["clipu2net"][field] = value
    (model / "config.json").write_text(json.dumps(config))
    code, err = _segment(tmp_path, model, capsys)
    assert code == 2 and message in err and str(model / "config.json") in err and "Traceback" not in err


def test_a_config_json_that_is_not_json_names_the_file(checkpoint, tmp_path, capsys):
    model = _copy(checkpoint, tmp_path / "ck")
    (model / "config.json").write_text('{"clipu2net": {')
    code, err = _segment(tmp_path, model, capsys)
    assert code == 2 and f"{model / 'config.json'} is not valid JSON" in err


@pytest.mark.parametrize("override, message", [
    ({"checkpoint_every": 0}, "checkpoint_every must be >= 1, got 0"),
    ({"lr": "fast"}, "lr must be a number, got 'fast'"),
    ({"max_steps": 1.5}, "max_steps must be a whole number"),
    ({"model": {"compact": {"image_size": -16}}}, "model.compact: CLIPU2NetConfig: image_size must be > 0"),
    ({"evaluation": {"threshold": 2}}, "evaluation: threshold must be > 0 and < 1"),
])
def test_the_training_config_is_validated_whole_when_read(tmp_path, override, message):
    """`checkpoint_every: 0` was a ZeroDivisionError after step 1, `lr: fast` a TypeError."""
    import yaml

    from langservo.training.config import load_train_config

    path = tmp_path / "train.yaml"
    path.write_text(yaml.safe_dump({"max_steps": 10, **override}))
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_train_config(path)


def test_the_committed_training_configs_still_load():
    from langservo.training.config import TrainConfig, load_train_config

    files = sorted((ROOT / "configs").rglob("*.yaml")) + sorted((ROOT / "configs").rglob("*.yml"))
    for f in files:
        load_train_config(f)
    builtin = ROOT / "langservo" / "segmentation" / "builtin" / "train_config.json"
    if builtin.is_file():
        data = json.loads(builtin.read_text())
        TrainConfig.from_dict(data.get("train", data) if isinstance(data, dict) else data)


def test_segment_of_a_missing_file_fails_at_once_without_torch(tmp_path):
    """Item 13: `segment missing.png` took 5-8 s to say so (torch loaded first). Measured in CPU seconds of
    the whole process (Python's start included), which a loaded machine does not inflate as it does wall time."""
    code = ("import resource, sys\nfrom langservo.cli import main\n"
            "rc = main(['segment', sys.argv[1], '--prompt', 'the lemon'])\n"
            "u = resource.getrusage(resource.RUSAGE_SELF)\n"
            "print(rc, 'torch' in sys.modules, round(u.ru_utime + u.ru_stime, 3))\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "missing.png")], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    rc, torch_loaded, cpu_s = out.stdout.split()
    assert rc == "2" and torch_loaded == "False", out.stderr
    assert "does not exist" in out.stderr and "Traceback" not in out.stderr
    assert float(cpu_s) < 1.0, f"{cpu_s} CPU s"


def test_segment_on_a_missing_cuda_device_is_a_clear_error(checkpoint, tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: the error is for machines without it")
    code, err = _segment(tmp_path, checkpoint, capsys, "--device", "cuda")
    assert code == 2 and "no CUDA GPU" in err and "Traceback" not in err
    code, err = _segment(tmp_path, checkpoint, capsys, "--device", "warp9")
    assert code == 2 and "is not a device name" in err
