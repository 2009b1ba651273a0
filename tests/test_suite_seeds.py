"""The suite over several seeds: seed lists, the table over seeds, multi-seed runs and merges."""

from __future__ import annotations

import json

import pytest

from langservo.pipeline.seeds import merge_seed_runs, parse_seeds, seed_dir, seeds_summary, write_seeds_report
from langservo.pipeline.results import AttemptLog, write_json_atomic


def _fake_run(folder, mode, successes):
    records = [{"task": t, "perception": mode, "attempt": i + 1, "success": ok, "reason": "r"}
               for t, oks in successes.items() for i, ok in enumerate(oks)]
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "results.json", records)
    return folder


def test_seed_lists_and_ranges():
    assert parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert parse_seeds("3,0,2-3") == (0, 2, 3)
    assert parse_seeds("7") == (7,)
    for bad in ("", "a", "4-2", "-1", "1,,2", "0-1000"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)


def test_table_over_seeds_gives_mean_range_and_interval(tmp_path):
    # seed 0: rg01 first try (1.0), rg02 second (0.5) -> 0.75; seed 1: 1.0 and 0.0 -> 0.5
    _fake_run(seed_dir(tmp_path, 0), "oracle", {"rg01": [True], "rg02": [False, True]})
    _fake_run(seed_dir(tmp_path, 1), "oracle", {"rg01": [True], "rg02": [False, False, False]})
    paths = write_seeds_report({0: [seed_dir(tmp_path, 0)], 1: [seed_dir(tmp_path, 1)]}, tmp_path)
    data = json.loads(paths["json"].read_text())
    avg = data["modes"]["oracle"]["average_success"]
    assert data["seeds"] == [0, 1]
    assert avg["mean"] == pytest.approx(0.625) and avg["min"] == 0.5 and avg["max"] == 0.75
    # two seeds: t(0.975, 1) = 12.706, sd = 0.1768 -> half-width 12.706 * 0.1768 / sqrt(2) = 1.588
    assert avg["ci95"] == pytest.approx(1.588, abs=1e-3)
    assert data["modes"]["oracle"]["per_seed"] == {"0": 0.75, "1": 0.5}
    row1 = data["modes"]["oracle"]["row_success"]["1"]  # rg01 and rg02 are both in the paper's row 1
    assert row1["mean"] == pytest.approx(0.625)
    md = paths["markdown"].read_text()
    assert "Mean over seeds 0, 1" in md and "62% (50%-75%)" in md and "**62.5%** ± 158.8 (50%-75%)" in md
    assert paths["chart"].stat().st_size > 0


def test_table_over_seeds_refuses_unlike_runs():
    one = {"modes": {"oracle": {"average_success": 1.0, "row_success": {"1": 1.0},
                                "tasks": {"rg01": {"score": 1.0}}}}}
    other = {"modes": {"oracle": {"average_success": 1.0, "row_success": {"1": 1.0},
                                  "tasks": {"rg02": {"score": 1.0}}}}}
    with pytest.raises(ValueError, match="other targets"):
        seeds_summary({0: one, 1: other})
    with pytest.raises(ValueError, match="no attempts for seed"):
        seeds_summary({0: one, 1: {"modes": {}}})
    with pytest.raises(ValueError, match="no seed"):
        seeds_summary({})


def test_merge_multi_seed_runs_of_several_modes(tmp_path):
    for s in (0, 1):
        _fake_run(seed_dir(tmp_path / "oracle", s), "oracle", {"rg01": [True]})
        _fake_run(seed_dir(tmp_path / "classical", s), "classical", {"rg01": [False, bool(s)]})
    paths = merge_seed_runs([tmp_path / "oracle", tmp_path / "classical"], tmp_path / "out")
    data = json.loads(paths["json"].read_text())
    assert data["modes"]["oracle"]["average_success"]["mean"] == 1.0
    assert data["modes"]["classical"]["average_success"]["mean"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="both"):
        merge_seed_runs([tmp_path / "oracle", tmp_path / "oracle"], tmp_path / "out2")
    # a run over fewer seeds gives a column over its own seeds, named in its title
    _fake_run(seed_dir(tmp_path / "short", 0), "model", {"rg01": [False, True]})
    paths = merge_seed_runs([tmp_path / "oracle", tmp_path / "short"], tmp_path / "out3")
    data = json.loads(paths["json"].read_text())
    assert data["seeds"] == [0, 1] and data["modes"]["model"]["seeds"] == [0]
    assert data["modes"]["model"]["average_success"]["mean"] == 0.5 and data["modes"]["oracle"]["seeds"] == [0, 1]
    assert "CLIPU2Net (ours), seeds 0 |" in paths["markdown"].read_text()


def test_cli_refuses_bad_seed_lists(capsys):
    from langservo.cli import main

    assert main(["suite", "--seeds", "2-1", "--tasks", "rg01"]) == 2
    assert "runs backwards" in capsys.readouterr().err
    assert main(["suite", "--seeds", "0-1", "--seed", "3", "--tasks", "rg01"]) == 2
    assert "not both" in capsys.readouterr().err


@pytest.mark.e2e
def test_cli_runs_every_seed_and_resumes(tmp_path, capsys):
    pytest.importorskip("pybullet")
    from langservo.cli import main

    args = ["suite", "--perception", "oracle", "--tasks", "rg01", "--attempts", "1", "--seeds", "0-1",
            "--image-size", "128", "--out", str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "seed 0: oracle" in out and "seed 1: oracle" in out and "mean success" in out
    for s in (0, 1):
        records = AttemptLog.for_folder(seed_dir(tmp_path, s)).records
        assert [r["seed"] for r in records] and {r["task"] for r in records} == {"rg01"}
        assert json.loads((seed_dir(tmp_path, s) / "run.json").read_text())["settings"]["seed"] == s
    data = json.loads((tmp_path / "suite.json").read_text())
    assert data["seeds"] == [0, 1] and data["modes"]["oracle"]["targets_run"] == 1
    assert main(args) == 0  # everything done: resumes with nothing to run
    assert "attempt" not in capsys.readouterr().out
