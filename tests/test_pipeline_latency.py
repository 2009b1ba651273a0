"""--async / --perception-latency: flags, the factory's wrapping, the suite's config, and one sim run (e2e)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from langservo.cli import main
from langservo.perception.background import BackgroundPerception
from langservo.perception.latency import SimulatedLatency, ThreadScheduler, WaitingPerception
from langservo.pipeline.perception_setup import PerceptionFactory, PerceptionSetupError, split_threads
from langservo.pipeline.suite_runner import SuiteConfig


class _Env:
    """What the factory needs from a simulated environment: masks, a clock and a way to wait."""

    def __init__(self) -> None:
        self.t = 0.0

    def mask(self, phrase):
        return np.ones((8, 8), bool)

    def sim_time(self):
        return self.t

    def wait(self, seconds):
        self.t += seconds


@pytest.fixture
def no_sim(monkeypatch):
    import langservo.pipeline.environment as environment

    def refuse(*args, **kwargs):
        raise AssertionError("the simulator (and so the robot) must not start")

    monkeypatch.setattr(environment, "make_sim_world", refuse)


@pytest.mark.parametrize("value", ["-1", "nan", "soon"])
def test_bad_latency_is_refused_by_the_parser(value, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["servo", "--task", "grasp the apple", "--perception-latency", value])
    assert exc.value.code == 2 and "--perception-latency" in capsys.readouterr().err


def test_classical_in_the_background_stops_before_the_robot_moves(tmp_path, capsys, no_sim):
    code = main(["servo", "--task", "grasp the apple", "--perception", "classical", "--async",
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "classical perception is a tracker already" in err and "before the robot moved" in err


def test_suite_config_checks_latency_settings():
    with pytest.raises(ValueError, match="tracker already"):
        SuiteConfig(perceptions=("classical",), background=True)
    with pytest.raises(ValueError, match="latency"):
        SuiteConfig(perceptions=("oracle",), perception_latency=-2.0)
    config = SuiteConfig(perceptions=("oracle",), perception_latency=2.0, background=True)
    factory = config.factory("oracle")
    assert factory.latency == 2.0 and factory.background


def test_factory_wraps_as_the_flags_say():
    env = _Env()
    assert PerceptionFactory("oracle").for_env(env).name == "oracle"
    waiting = PerceptionFactory("oracle", latency=1.5).for_env(env)
    assert isinstance(waiting, WaitingPerception)
    waiting.saliency(np.zeros((8, 8, 3), np.uint8), ["x"])
    assert env.t == pytest.approx(1.5)
    simulated = PerceptionFactory("oracle", latency=2.0, background=True).for_env(env)
    assert isinstance(simulated, BackgroundPerception) and isinstance(simulated.scheduler, SimulatedLatency)
    assert simulated.name == "oracle+track"
    threaded = PerceptionFactory("oracle", background=True).for_env(env)
    assert isinstance(threaded.scheduler, ThreadScheduler)
    threaded.close()


def test_a_latency_needs_an_environment_that_can_wait():
    class NoClock:
        def mask(self, phrase):
            return np.ones((8, 8), bool)

    with pytest.raises(PerceptionSetupError, match="env.wait"):
        PerceptionFactory("oracle", latency=1.0).for_env(NoClock())


def test_split_threads_keeps_a_core_for_the_loop():
    assert split_threads(2) == (1, 1) and split_threads(16) == (15, 1) and split_threads(1) == (1, 1)


@pytest.mark.e2e
def test_grasp_with_a_slow_oracle_in_the_background_succeeds(tmp_path, capsys):
    """rg01 with the oracle's masks as a segmenter of 1.0 s simulated latency, tracking in between."""
    pytest.importorskip("pybullet")
    out = tmp_path / "run"
    code = main(["servo", "--task", "grasp the apple", "--perception", "oracle", "--image-size", "128",
                 "--view", "top", "--perception-latency", "1.0", "--async", "--no-video", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    log = json.loads((out / "servo.json").read_text())
    assert log["success"] is True and log["perception_latency"] == 1.0 and log["async"] is True
    record = log["stages"][0]["perception"]
    assert record["mode"] == "oracle+track" and record["scheduler"] == "simulated" and record["waits"] >= 1
    delivered = [r for r in record["results"] if r["frames_compensated"] > 0]
    assert delivered and all(r["latency_s"] == pytest.approx(1.0, abs=0.01) for r in delivered)
    assert len(record["results"]) < record["frames"]  # tracked frames between results
