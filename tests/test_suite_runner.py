"""The suite runner: attempt records, resuming after an interruption, the table it writes."""

from __future__ import annotations

import dataclasses
import json

import pytest

from langservo.pipeline.suite_runner import SuiteConfig, attempt_seed, run_suite


class _Interrupt(Exception):
    pass


def _records(folder):
    from langservo.pipeline.results import AttemptLog

    return AttemptLog.for_folder(folder).records


def test_config_checks():
    with pytest.raises(ValueError, match="perception"):
        SuiteConfig(perceptions=("telepathy",))
    with pytest.raises(ValueError, match="attempts"):
        SuiteConfig(attempts=4)
    with pytest.raises(KeyError, match="unknown task id"):
        SuiteConfig(tasks=("zz99",))
    assert len(SuiteConfig().rows()) == 46


def test_attempt_seeds_are_stable_and_distinct():
    assert attempt_seed(0, "rg01", 1) == attempt_seed(0, "rg01", 1)
    assert len({attempt_seed(0, t, a) for t in ("rg01", "rg02") for a in (1, 2, 3)}) == 6


@pytest.mark.e2e
def test_suite_resumes_without_redoing_finished_attempts(tmp_path):
    pytest.importorskip("pybullet")
    from langservo.pipeline.environment import make_sim_world

    config = SuiteConfig(perceptions=("oracle",), tasks=("rg01", "po03"), attempts=1, out_dir=tmp_path,
                         image_size=128)
    world = make_sim_world(128)
    lines: list[str] = []

    def stop_after_first(line: str) -> None:
        lines.append(line)
        raise _Interrupt  # as if the run were killed right after the first attempt was written

    try:
        with pytest.raises(_Interrupt):
            run_suite(config, log=stop_after_first, world=world)
        first = _records(tmp_path)
        assert [(r["task"], r["attempt"]) for r in first] == [("rg01", 1)]
        summary = run_suite(config, log=lines.append, world=world)
    finally:
        world.close()
    records = _records(tmp_path)
    assert [(r["task"], r["attempt"]) for r in records] == [("rg01", 1), ("po03", 1)]
    assert records[0] == first[0]  # not redone
    for r in records:
        assert isinstance(r["success"], bool) and r["reason"] and r["perception"] == "oracle"
        assert {"start", "iterations", "final_errors", "duration_s"} <= r.keys()
        assert r["start"]["view"] in ("top", "front") and len(r["start"]["start_joints"]) == 7
    assert len(lines) == 2 and lines[1].startswith("po03")
    table = (tmp_path / "suite.md").read_text()
    assert "Oracle masks" in table and "Acc (rules)" in table
    assert set(summary["average_success"]) == {"oracle"}
    suite = json.loads((tmp_path / "suite.json").read_text())
    assert set(suite["modes"]["oracle"]["tasks"]) == {"rg01", "po03"}
    assert isinstance(suite["meta"]["cpu"], str) and suite["meta"]["cpu"]  # outcomes depend on the CPU too
    # a third run has nothing left to do
    assert run_suite(config, log=lines.append)["targets_run"] == {"oracle": 2} and len(lines) == 2


def _fake_run(folder, mode, successes):
    from langservo.pipeline.results import write_json_atomic

    records = [{"task": t, "perception": mode, "attempt": i + 1, "success": ok, "reason": "r"}
               for t, oks in successes.items() for i, ok in enumerate(oks)]
    write_json_atomic(folder / "results.json", records)
    return folder


def test_merge_runs_builds_one_table_and_refuses_double_modes(tmp_path):
    from langservo.pipeline.suite_runner import merge_runs

    a = _fake_run(tmp_path / "a", "oracle", {"rg01": [True], "rg02": [False, True]})
    b = _fake_run(tmp_path / "b", "classical", {"rg01": [False, False, False]})
    paths = merge_runs([a, b], tmp_path / "out")
    suite = json.loads(paths["json"].read_text())
    assert suite["modes"]["oracle"]["average_success"] == pytest.approx(0.75)
    assert suite["modes"]["classical"]["average_success"] == 0.0
    assert len(_records(tmp_path / "out")) == 6
    with pytest.raises(ValueError, match="both"):
        merge_runs([a, a], tmp_path / "out2")


def test_worker_shares_interleave_the_targets():
    from langservo.pipeline.suite_runner import worker_shares

    shares = worker_shares(SuiteConfig(tasks=("rg01", "rg02", "rg03", "pp01", "po03")), 2)
    assert [s.tasks for s in shares] == [("rg01", "rg03", "po03"), ("rg02", "pp01")]
    assert [s.out_dir.name for s in shares] == ["1-of-2", "2-of-2"]
    assert len(worker_shares(SuiteConfig(tasks=("rg01",)), 4)) == 1  # never an empty share
    assert len(worker_shares(SuiteConfig(), 3)) == 3
    with pytest.raises(ValueError, match="workers"):
        worker_shares(SuiteConfig(), 0)
    from langservo.cli import main

    assert main(["suite", "--workers", "0", "--tasks", "rg01"]) == 2


@pytest.mark.e2e
def test_parallel_suite_matches_the_serial_one_and_resumes(tmp_path):
    pytest.importorskip("pybullet")
    from langservo.pipeline.suite_runner import run_suite_parallel

    tasks = ("pp01", "pp09")  # pp09 ran differently after pp01 in a reused simulator
    serial = SuiteConfig(perceptions=("oracle",), tasks=tasks, attempts=1, out_dir=tmp_path / "serial", image_size=128)
    run_suite(serial, log=lambda line: None)
    parallel = SuiteConfig(perceptions=("oracle",), tasks=tasks, attempts=1, out_dir=tmp_path / "par", image_size=128)
    summary = run_suite_parallel(parallel, 2)  # real processes, one simulator each
    assert summary["targets_run"] == {"oracle": 2}
    par = _records(tmp_path / "par")
    ser = _records(tmp_path / "serial")
    key = lambda r: (r["task"], r["attempt"], r["seed"], r["success"], r["start"]["start_joints"],  # noqa: E731
                     r["iterations"], r["final_errors"])
    # each attempt depends on (seed, task, attempt) only: its scene and the whole run (a new simulator each,
    # so pp09 after pp01 in one process runs as pp09 alone in the other)
    assert sorted(map(key, par)) == sorted(map(key, ser))
    assert (tmp_path / "par" / "suite.md").is_file() and (tmp_path / "par" / "workers" / "2-of-2").is_dir()
    before = (tmp_path / "par" / "workers" / "1-of-2" / "results.jsonl").read_text()
    run_suite_parallel(parallel, 2)  # nothing left to do: the shares' logs are kept as they were
    assert (tmp_path / "par" / "workers" / "1-of-2" / "results.jsonl").read_text() == before
    assert len(_records(tmp_path / "par")) == 2
    # a serial run's folder, run on in parallel over other rows: the attempts it held are kept, not run again
    run_suite_parallel(dataclasses.replace(serial, tasks=("rg01", "rg02")), 2)
    grown = _records(tmp_path / "serial")
    assert sorted(r["task"] for r in grown) == ["pp01", "pp09", "rg01", "rg02"]
    assert sorted(map(key, [r for r in grown if r["task"].startswith("pp")])) == sorted(map(key, ser))
    shares = [_records(d) for d in sorted((tmp_path / "serial" / "workers").iterdir())]
    assert [[r["task"] for r in share] for share in shares] == [["rg01"], ["rg02"]]
