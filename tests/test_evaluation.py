"""Metrics against hand-computed values, and `langservo eval` on the fixtures with a tiny model."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures.builders import make_dis5k, make_phrasecut, make_sim, make_umd, tiny_model

from langservo.cli import main
from langservo.evaluation.metrics import ReferringIoU, SaliencyMetrics, intersection_union
from langservo.evaluation.runner import evaluate_iou, evaluate_saliency
from langservo.evaluation.tables import format_table
from langservo.data.phrasecut import PhraseCutDataset
from langservo.data.simulated import SimulatedReferringDataset


def _box(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_miou_and_ciou_by_hand():
    acc = ReferringIoU(threshold=0.5)
    gt1, gt2 = _box(10, 10, 0, 4, 0, 4), _box(10, 10, 0, 10, 0, 10)   # 16 px, 100 px
    p1 = _box(10, 10, 0, 4, 0, 2).astype(float)                         # I 8, U 16 -> 0.5
    p2 = _box(10, 10, 0, 10, 0, 5).astype(float) * 0.9                  # I 50, U 100 -> 0.5
    assert acc.add(p1, gt1, kind="object") == pytest.approx(0.5)
    assert acc.add(p2, gt2, kind="part", parent=gt2 | True) == pytest.approx(0.5)
    assert acc.add(np.full((10, 10), 0.49), gt1) == 0.0                 # below threshold: empty
    assert acc.add(np.ones((10, 10)) * 0.7, np.zeros((10, 10), bool)) is None  # negative task
    r = acc.results()
    assert r["miou"] == pytest.approx(1.0 / 3) and r["tasks"] == 3
    assert r["ciou"] == pytest.approx((8 + 50 + 0) / (16 + 100 + 16))
    assert r["miou_object"] == pytest.approx(0.5) and r["tasks_part"] == 1
    assert r["negative_fp"] == 1.0 and r["negative_tasks"] == 1
    assert r["part_object_iou"] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        intersection_union(np.zeros((2, 2), bool), np.zeros((3, 3), bool))


def test_saliency_metrics_perfect_and_inverted():
    gt = _box(32, 32, 8, 24, 4, 20)
    perfect, wrong = SaliencyMetrics(hce=True), SaliencyMetrics()
    perfect.add(gt.astype(np.float32), gt)
    wrong.add((~gt).astype(np.float32), gt)
    p, w = perfect.results(), wrong.results()
    assert p["mae"] == 0.0 and p["s_measure"] == pytest.approx(1.0) and p["max_f"] == pytest.approx(1.0, abs=2e-3)
    # py_sod_metrics' F/E curves can exceed 1 by ~1e-3 (its EPS and 256-level thresholds)
    assert p["weighted_f"] == pytest.approx(1.0, abs=2e-3) and p["max_e"] == pytest.approx(1.0, abs=2e-3)
    assert p["hce"] == 0.0
    assert w["mae"] == pytest.approx(1.0) and w["s_measure"] < 0.1 and "hce" not in w
    with pytest.raises(ValueError):
        SaliencyMetrics().results()


def test_runner_with_an_oracle_predictor(tmp_path):
    root = make_phrasecut(tmp_path / "pc")
    ds = PhraseCutDataset(root, "test", templates=False)
    truth = {(ds.image_key(i), ds[i].phrase): ds[i].mask for i in range(len(ds))}
    calls = []

    def oracle(image, prompts):
        calls.append(len(prompts))
        key = next(k for k in truth if k[1] == prompts[0] and truth[k].shape == image.shape[:2])
        return np.stack([truth[(key[0], p)].astype(np.float32) for p in prompts])

    r = evaluate_iou(oracle, ds)
    assert r["miou"] == pytest.approx(1.0) and r["ciou"] == pytest.approx(1.0)
    assert calls == [2, 2]  # one call per image, all its prompts at once
    assert evaluate_iou(oracle, ds, limit=3)["tasks"] == 3
    sal = evaluate_saliency(oracle, ds)
    assert sal["mae"] == 0.0 and sal["count"] == 4


def test_tables_have_the_paper_columns():
    t = format_table("dis5k", {"max_f": 0.846, "weighted_f": 0.779, "mae": 0.054, "s_measure": 0.858,
                               "max_e": 0.899, "hce": 1326})
    assert "| F^m_beta | F^w_beta | MAE | S_alpha | E^m_phi | HCE_gamma |" in t and "| 0.846 |" in t and "1326" in t
    assert "| mIoU | cIoU |" in format_table("phrasecut", {"miou": 0.5})
    with pytest.raises(ValueError):
        format_table("voc", {})


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("model")
    corpus = ["red box", "blue boxes", "the knife", "the handle of the knife", "the cup", "bag",
              "the red box", "the blue ball", "the green cup", "the handle of the red box"]
    return tiny_model(base, corpus)[1]


@pytest.mark.parametrize("dataset,builder,keys", [
    ("phrasecut", make_phrasecut, {"miou", "ciou"}),
    ("umd", make_umd, {"mae", "s_measure", "weighted_f", "max_f"}),
    ("dis5k", make_dis5k, {"max_f", "weighted_f", "mae", "s_measure", "max_e", "hce"}),
    ("sim", make_sim, {"miou", "ciou", "miou_object", "miou_part", "negative_fp", "part_object_iou"}),
])
def test_eval_cli_json_on_fixtures(dataset, builder, keys, model_dir, tmp_path, capsys):
    root = builder(tmp_path / dataset)
    out = tmp_path / "m.json"
    rc = main(["eval", "--model", str(model_dir), "--dataset", dataset, "--root", str(root), "--json",
               "--out", str(out), "--fp32"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert keys <= set(printed["metrics"]) and printed["dataset"] == dataset and printed["split"] == "test"
    assert json.loads(out.read_text()) == printed
    # only the simulated data is hashed (the others would mean hashing an image collection)
    assert ("data_sha256" in printed) == (dataset == "sim")


def test_eval_cli_table_and_errors(model_dir, tmp_path, capsys):
    root = make_sim(tmp_path / "sim")
    assert main(["eval", "--model", str(model_dir), "--dataset", "sim", "--root", str(root),
                 "--out", str(tmp_path / "x.json")]) == 0
    text = capsys.readouterr().out
    assert "| Model | mIoU | cIoU | mIoU obj | mIoU part |" in text
    fp = SimulatedReferringDataset(root, "test").fingerprint()
    assert f"data fingerprint (sha256 of the split's files): {fp}" in text
    assert main(["eval", "--model", str(model_dir), "--dataset", "sim", "--root", str(tmp_path / "nope")]) == 2
    assert main(["eval", "--model", str(tmp_path / "nomodel"), "--dataset", "sim", "--root", str(root)]) == 2
    assert "cannot load the model" in capsys.readouterr().err
    assert len(SimulatedReferringDataset(root, "test", include_negatives=True)) == 2 * 4
