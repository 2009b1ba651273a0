"""Control rate through ROS against the in-process loop: same task, same scene, same machine.

"put the strawberry in the bowl" (pp01, seed 1, top view, oracle masks, 160 px): the servo iterations per
second of the grasp and place stages (a) in process on SimTaskEnvironment, as fast as the simulator goes
(it simulates each 0.1 s motion faster than real time), (b) in process paced to the wall clock (each
0.1 s motion takes 0.1 s, as on an arm), (c) through roscore with `langservo ros sim` + `langservo ros node`
as separate processes. Reports (c)/(a) and (c)/(b). Needs ROS 1 (`make ros-setup`).

    python bench/ros.py [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

REPO = Path(__file__).resolve().parents[1]
TASK = "put the strawberry in the bowl"


def _rate(steps: dict[str, list[float]]) -> float:
    """Servo iterations per second: steps over the time from each stage's first to its last step (the
    primitives, instant in process and timed motions on a robot, are not control steps)."""
    its = sum(len(t) - 1 for t in steps.values() if len(t) > 1)
    secs = sum(t[-1] - t[0] for t in steps.values() if len(t) > 1)
    return its / secs if secs else 0.0


class _Paced:
    """A robot whose motions take their wall-clock duration (as a real arm's do)."""

    def __init__(self, robot) -> None:  # noqa: ANN001
        self._r = robot

    def __getattr__(self, name: str):  # noqa: ANN204
        return getattr(self._r, name)

    def command_velocity(self, v, duration: float) -> None:  # noqa: ANN001
        t0 = time.perf_counter()
        self._r.command_velocity(v, duration)
        time.sleep(max(0.0, duration - (time.perf_counter() - t0)))


def in_process(paced: bool) -> dict:
    from langservo.perception import OraclePerception
    from langservo.pipeline.environment import SimTaskEnvironment
    from langservo.pipeline.runner import run_task
    from langservo.sim import SimConfig, SimWorld
    from langservo.sim.config import SimRobotConfig

    world = SimWorld(SimConfig(image_size=160, seed=1, robot=SimRobotConfig(axes=("vx", "vy", "vz", "wx", "wy", "wz"))))
    env = SimTaskEnvironment.reset(world, "pp01", 1, view="top")
    if paced:
        world.robot = _Paced(world.robot)  # the env's robot property reads world.robot
    steps: dict[str, list[float]] = {}
    r = run_task(TASK, env, OraclePerception(env.mask),
                 on_step=lambda e: steps.setdefault(e.stage, []).append(time.perf_counter()))
    world.close()
    return {"success": r.success, "rate_hz": _rate(steps)}


def _ros_argv(port: int, record: Path, sim_args: list[str]) -> list[list[str]]:
    cli = [sys.executable, "-m", "langservo.cli", "ros"]
    return [["roscore", "-p", str(port)],
            cli + ["sim", "_task:=pp01", "_seed:=1", "_view:=top", "_test_masks:=true", *sim_args],
            cli + ["node", "_perception:=oracle", "_test_oracle:=true", "_masks_topic:=/langservo_sim/test/masks",
                   "_masks_legend_topic:=/langservo_sim/test/legend",
                   "_depth_topic:=camera/aligned_depth_to_color/image_raw",
                   "_view_service:=/langservo_sim/view_place_target"],
            [sys.executable, str(REPO / "tests" / "ros_probe.py"), "record", str(record)]]


def through_ros(sim_args: list[str], timeout: float = 400) -> dict:
    with TemporaryDirectory() as tmp:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOME=tmp,
                   ROS_LOG_DIR=tmp, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
        record = Path(tmp) / "record.jsonl"
        procs = []
        try:
            for a in _ros_argv(port, record, sim_args):
                procs.append(subprocess.Popen(a, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                              start_new_session=True))
                time.sleep(3.0)
            subprocess.run([sys.executable, str(REPO / "tests" / "ros_probe.py"), "task", TASK], env=env, check=True,
                           timeout=120)
            out = subprocess.run(["rostopic", "echo", "-n", "1", "/langservo/result"], env=env, capture_output=True,
                                 text=True, timeout=timeout).stdout
            import yaml

            result = json.loads(yaml.safe_load(out.split("\n---")[0])["data"])
            steps: dict[str, list[float]] = {}
            for line in record.read_text().splitlines():
                row = json.loads(line)
                if row["topic"] == "/langservo/progress" and json.loads(row["data"]).get("event") == "step":
                    steps.setdefault(json.loads(row["data"])["stage"], []).append(row["t"])
        finally:
            for p in reversed(procs):
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGINT)
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
    return {"success": result["success"], "reason": result["reason"], "rate_hz": _rate(steps)}


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 3) if b else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=1,
                    help="rounds of the three runs, interleaved so that the machine's load falls on each alike")
    # 30 Hz: what an eye-in-hand RealSense delivers; each ROS step waits for a frame taken after its motion.
    ap.add_argument("--camera-rate", type=float, default=30.0,
                    help="the simulated camera's frame rate (Hz; default 30, a RealSense's colour rate)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    if not args.camera_rate > 0:
        ap.error(f"--camera-rate must be > 0 Hz, got {args.camera_rate}")
    sim_args = [f"_camera_rate:={args.camera_rate}"]
    rounds = []
    for _ in range(args.repeats):
        res = {"in_process": in_process(False), "in_process_paced": in_process(True), "ros": through_ros(sim_args)}
        ros = res["ros"]["rate_hz"]
        res["ratio_to_in_process"] = _ratio(ros, res["in_process"]["rate_hz"])
        res["ratio_to_paced"] = _ratio(ros, res["in_process_paced"]["rate_hz"])
        rounds.append(res)
        print(json.dumps(res, indent=None if args.json else 2), flush=True)
    if args.repeats > 1:
        summary = {k: sorted(r[k] for r in rounds if r[k] is not None)
                   for k in ("ratio_to_in_process", "ratio_to_paced")}
        print(json.dumps({"ratios": summary}, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
