"""Run folders: one process at a time, and resumes only under the recorded settings (issue 21 items 1-3)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from langservo.pipeline.results import AttemptLog, RunFolderError
from langservo.pipeline.runfolder import RunFolder, RunSettings
from langservo.pipeline.suite_runner import SuiteConfig, run_suite

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
HOLD = ("import sys, time\nfrom langservo.pipeline.runfolder import RunFolder\n"
        "with RunFolder(sys.argv[1]):\n    print('locked', flush=True)\n    time.sleep(60)\n")


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "langservo.cli", *args], capture_output=True, text=True,
                          env=ENV, timeout=timeout, cwd=ROOT)


def test_a_second_process_on_a_folder_refuses_at_once_naming_the_holder(tmp_path):
    """Item 1: two suites on one --out both ran, and the log kept only one's attempts."""
    folder = tmp_path / "D"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert holder.stdout.readline().strip() == "locked"
        t0 = time.perf_counter()
        second = _cli("suite", "--perception", "oracle", "--tasks", "rg06", "--attempts", "1", "--out", str(folder))
        assert second.returncode == 2, second.stderr
        assert f"{folder} is in use by another suite run (PID {holder.pid})" in second.stderr
        assert "Traceback" not in second.stderr and time.perf_counter() - t0 < 30  # no attempt was run
        assert not (folder / "results.jsonl").exists()
    finally:
        holder.kill()
        holder.wait()
    with RunFolder(folder):  # the kernel released the dead holder's lock
        pass


def test_the_lock_is_held_until_the_folder_is_left(tmp_path):
    with RunFolder(tmp_path):
        with pytest.raises(RunFolderError, match=f"PID {os.getpid()}"):
            RunFolder(tmp_path).__enter__()
    with RunFolder(tmp_path):
        pass
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="is a file"):
        RunFolder(tmp_path / "file").__enter__()


def _settings(**changes) -> RunSettings:
    base = SuiteConfig(perceptions=("oracle",), tasks=("rg01",), attempts=1, seed=0, image_size=336)
    import dataclasses

    return RunSettings.of(dataclasses.replace(base, **changes))


def test_a_resume_with_other_settings_is_refused_listing_the_differences(tmp_path):
    """Item 2: `--seed 5 --image-size 224` into a seed-0 336 px folder reran nothing and claimed seed 5."""
    with RunFolder(tmp_path) as folder:
        folder.check_settings(_settings(), has_attempts=False, info={"started_at_commit": "abc"})
        AttemptLog.for_folder(tmp_path).append({"task": "rg01", "perception": "oracle", "attempt": 1,
                                                "success": True, "reason": "ok"})
    recorded = json.loads((tmp_path / "run.json").read_text())
    assert recorded["settings"]["seed"] == 0 and recorded["settings"]["image_size"] == 336
    assert recorded["started_at_commit"] == "abc" and len(recorded["settings"]["code"]) == 16
    config = SuiteConfig(perceptions=("oracle",), tasks=("rg01",), attempts=1, seed=5, image_size=224, out_dir=tmp_path)
    with pytest.raises(RunFolderError) as err:
        run_suite(config, log=lambda line: None)  # refused before any simulator starts
    message = str(err.value)
    assert "seed: 0 recorded, 5 now" in message and "image_size: 336 recorded, 224 now" in message
    assert "planner" not in message and "choose another --out" in message
    with RunFolder(tmp_path) as folder:  # the same settings resume
        folder.check_settings(_settings(), has_attempts=True)
    empty = tmp_path / "empty"
    with RunFolder(empty) as folder:  # a folder without attempts takes the new settings
        folder.check_settings(_settings(), has_attempts=False)
        folder.check_settings(_settings(seed=5), has_attempts=False)
    assert json.loads((empty / "run.json").read_text())["settings"]["seed"] == 5


def test_settings_record_model_and_code_and_an_explicit_code_change(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text("{}")
    a = _settings(perceptions=("model",), model_dir=str(model))
    (model / "config.json").write_text('{"image_size": 224}')
    b = _settings(perceptions=("model",), model_dir=str(model))
    assert a.model != b.model and a.code == b.code and _settings().model is None
    assert b.differences(a.to_dict()) == [f"model: {a.model!r} recorded, {b.model!r} now"]
    run = tmp_path / "run"
    with RunFolder(run) as folder:
        folder.check_settings(_settings(), has_attempts=False)
    old = json.loads((run / "run.json").read_text())
    old["settings"]["code"] = "0123456789abcdef"
    (run / "run.json").write_text(json.dumps(old))
    with RunFolder(run) as folder, pytest.raises(RunFolderError, match="allow-code-change"):
        folder.check_settings(_settings(), has_attempts=True)
    with RunFolder(run) as folder:
        folder.check_settings(_settings(), has_attempts=True, allow_code_change=True)
    assert json.loads((run / "run.json").read_text())["code_history"] == ["0123456789abcdef", _settings().code]


def test_attempts_without_recorded_settings_are_not_resumed(tmp_path):
    from langservo.pipeline.results import write_json_atomic

    write_json_atomic(tmp_path / "results.json", [{"task": "rg01", "perception": "oracle", "attempt": 1,
                                                   "success": True, "reason": "ok"}])
    with RunFolder(tmp_path) as folder, pytest.raises(RunFolderError, match="no run.json"):
        folder.check_settings(_settings(), has_attempts=True)


def _children(pid: int) -> list[int]:
    """PIDs of the pool workers whose parent is `pid`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"spawn_main" in cmd:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start_two_workers(out: Path) -> tuple[subprocess.Popen, list[int]]:
    proc = subprocess.Popen([sys.executable, "-m", "langservo.cli", "suite", "--perception", "oracle", "--tasks",
                             "pp01,pp09", "--attempts", "1", "--image-size", "64", "--workers", "2", "--out", str(out)],
                            env=ENV, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2:
        time.sleep(0.2)
        workers = _children(proc.pid)
    assert len(workers) == 2, f"no two workers: {proc.poll()} {workers}"
    time.sleep(3)  # let the workers get into their first attempt
    return proc, workers


def _gone(pids: list[int], within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.e2e
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killing_a_parallel_suite_kills_its_workers(tmp_path):
    """Item 3: after a SIGKILL of the parent its workers ran on, beside any restart."""
    pytest.importorskip("pybullet")
    import signal

    proc, workers = _start_two_workers(tmp_path / "run")
    try:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        assert _gone(workers, 2.0), [w for w in workers if _alive(w)]
    finally:
        for w in workers:
            if _alive(w):
                os.kill(w, signal.SIGKILL)


@pytest.mark.e2e
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_sigterm_and_sigint_stop_a_parallel_suite_within_two_seconds(tmp_path, signame):
    pytest.importorskip("pybullet")
    import signal

    out = tmp_path / "run"
    proc, workers = _start_two_workers(out)
    try:
        t0 = time.monotonic()
        os.kill(proc.pid, getattr(signal, signame))
        proc.wait(5)
        assert time.monotonic() - t0 < 2.0 and _gone(workers, 0.5)
        # Ctrl-C may end in Python's own "killed by SIGINT" (-2) where the interrupt passed exec'd code
        assert proc.returncode in ((130,) if signame == "SIGTERM" else (130, -2))
        assert "rerun the same command to resume" in proc.stderr.read()
        for share in (out / "workers").glob("*"):  # every share's log reads back (none may have started)
            AttemptLog.for_folder(share)
        with RunFolder(out):  # nothing holds the folder
            pass
    finally:
        for w in [proc.pid, *workers]:
            if _alive(w):
                os.kill(w, signal.SIGKILL)


@pytest.mark.e2e
def test_sigterm_stops_a_single_process_suite_within_two_seconds_with_its_log_valid(tmp_path):
    pytest.importorskip("pybullet")
    import signal

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "langservo.cli", "suite", "--perception", "oracle", "--tasks",
                             "pp01,pp09", "--attempts", "1", "--image-size", "64", "--out", str(out)],
                            env=ENV, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (out / "run.json").is_file():
            time.sleep(0.1)
        assert (out / "run.json").is_file(), proc.poll()
        time.sleep(2)  # into the first attempt
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(5)
        took, err = time.monotonic() - t0, proc.stderr.read()
        assert took < 2.0 and proc.returncode == 130, (took, proc.returncode, err[-2000:])
        assert "rerun the same command to resume" in err
        AttemptLog.for_folder(out)
        with RunFolder(out):
            pass
    finally:
        if proc.poll() is None:
            proc.kill()
