"""The ROS node and the simulated ROS robot through a real roscore, as separate processes.

Each test starts roscore on a free port (its own ROS_MASTER_URI, ROS_HOME and log folder), `langservo ros
sim`, `langservo ros node` and a recorder (tests/ros_probe.py), each in its own process group; the fixture's
finalizer stops them all, also when a test fails. Skipped only where ROS 1 is not installed (CI installs it:
`make ros-setup`). Oracle masks come through the test hook (the sim's ~test/masks, the node's ~test_oracle).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rospy")
if shutil.which("roscore") is None:
    pytest.skip("roscore is not installed (make ros-setup)", allow_module_level=True)

pytestmark = pytest.mark.e2e
REPO = Path(__file__).resolve().parents[1]
PROBE = REPO / "tests" / "ros_probe.py"
TASK = "put the strawberry in the bowl"
SIM_ARGS = ["_task:=pp01", "_seed:=1", "_view:=top", "_test_masks:=true"]
NODE_ARGS = ["_perception:=oracle", "_test_oracle:=true", "_masks_topic:=/langservo_sim/test/masks",
             "_masks_legend_topic:=/langservo_sim/test/legend", "_depth_topic:=camera/aligned_depth_to_color/image_raw",
             "_view_service:=/langservo_sim/view_place_target"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Ros:
    """roscore and the processes of one test; `close()` ends every process group it started."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        port = _free_port()
        self.env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
                        ROS_HOME=str(tmp / "ros_home"), ROS_LOG_DIR=str(tmp / "ros_log"),
                        PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
        self.procs: dict[str, subprocess.Popen] = {}
        self.start("roscore", ["roscore", "-p", str(port)])
        self._wait_master()
        self.record = tmp / "record.jsonl"
        self._offset = 0
        self.rows: list[dict] = []

    def start_recorder(self, *flags: str) -> None:
        """tests/ros_probe.py recording (flags: --joint, --overlay), once it subscribed."""
        self.start("recorder", [sys.executable, str(PROBE), "record", str(self.record), *flags])
        self.wait_for(lambda x: x["topic"] == "probe", 30, "the recorder")

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs[name] = p
        return p

    def langservo(self, name: str, what: str, args: list[str]) -> subprocess.Popen:
        return self.start(name, [sys.executable, "-m", "langservo.cli", "ros", what, *args])

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def _wait_master(self) -> None:
        import rosgraph

        master = rosgraph.Master("/langservo_test", master_uri=self.env["ROS_MASTER_URI"])
        end = time.time() + 30
        while time.time() < end:
            try:
                master.getPid()
                return
            except Exception:  # noqa: BLE001 - not up yet
                time.sleep(0.2)
        raise RuntimeError("roscore did not come up in 30 s:\n" + self.log("roscore"))

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs[name]
        if p.poll() is None:
            os.killpg(p.pid, sig)
            p.wait(10)

    def close(self) -> None:
        for name in reversed(list(self.procs)):
            p = self.procs[name]
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in self.procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)

    # --- what the recorder saw --------------------------------------------------------------------
    def poll(self) -> list[dict]:
        if self.record.exists():
            with open(self.record) as fh:
                fh.seek(self._offset)
                chunk = fh.read()
            complete = chunk[:chunk.rfind("\n") + 1]
            self._offset += len(complete.encode())
            self.rows += [json.loads(line) for line in complete.splitlines() if line]
        return self.rows

    def wait_for(self, pred, timeout: float, what: str) -> dict:
        end = time.time() + timeout
        while time.time() < end:
            for r in self.poll():
                if pred(r):
                    return r
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; node log:\n{self._tail('node')}")

    def _tail(self, name: str) -> str:
        try:
            return self.log(name)[-3000:]
        except FileNotFoundError:
            return "(no log)"

    def topic(self, name: str) -> list[dict]:
        return [r for r in self.poll() if r["topic"] == name]

    def send_task(self, text: str = TASK) -> None:
        subprocess.run([sys.executable, str(PROBE), "task", text], env=self.env, check=True, timeout=60)

    def service(self, name: str) -> str:
        return subprocess.run(["rosservice", "call", name], env=self.env, capture_output=True, text=True,
                              timeout=30).stdout

    def result(self, timeout: float) -> dict:
        r = self.wait_for(lambda r: r["topic"] == "/langservo/result", timeout, "the node's ~result")
        return json.loads(r["data"])

    def grasp_steps(self, n: int, timeout: float = 120) -> None:
        self.wait_for(lambda r: r["topic"] == "/langservo/progress" and json.loads(r["data"]).get("iteration", -1)
                      >= n, timeout, f"{n} servo iterations")


@pytest.fixture
def ros(tmp_path: Path):
    r = Ros(tmp_path)
    try:
        yield r
    finally:
        r.close()


# The fault tests do not need the task to succeed: a small camera keeps the sim near its frame rate on a
# loaded machine, so that the 0.5 s camera rule is not tripped before the test stops the camera.
FAULT_SIM = ["_image_size:=96"]


def _start(ros: Ros, node_args: list[str] = (), sim_args: list[str] = FAULT_SIM, record: tuple[str, ...] = ()) -> None:
    ros.start_recorder(*record)
    ros.langservo("sim", "sim", SIM_ARGS + list(sim_args))
    ros.langservo("node", "node", NODE_ARGS + list(node_args))
    ros.wait_for(lambda r: r["topic"] == "/joint_states", 120, "the sim's joint states")


def _first_logged(log: str, words: str, after: float) -> float:
    """Wall time of the first rospy log line after `after` that contains `words` ("[ERROR] [1797.. ]: ...")."""
    for line in log.splitlines():
        if words in line and line.startswith("[") and "] [" in line:
            t = float(line.split("] [", 1)[1].split("]", 1)[0])
            if t >= after:
                return t
    raise AssertionError(f"{words!r} not logged after {after}:\n{log[-2000:]}")


def _moving(r: dict) -> bool:
    return r["topic"] == "/servo/command" and any(abs(x) > 1e-9 for x in r["v"])


def test_strawberry_in_the_bowl_through_ros(ros: Ros) -> None:
    # The shared test machine runs the sim far below its camera rate at times; the generous limits here keep
    # this a test of the loop, the fault tests below hold the real 0.2 s / 0.5 s limits.
    _start(ros, ["_max_image_age:=3.0"], ["_dead_man:=1.0"])
    ros.send_task()
    result = ros.result(400)
    assert result["success"], result
    assert [s["stage"] for s in result["stages"]] == ["grasp", "place"]
    assert all(s["converged"] for s in result["stages"])
    # The strawberry's depth was measured (its region comes from the place stage's first frame).
    assert "assumed" not in result["stages"][1]["primitive"]["reason"], result["stages"][1]
    t_done = time.time()
    truth = ros.wait_for(lambda r: r["topic"] == "/langservo_sim/test/ground_truth" and r["t"] > t_done + 1.0,
                         10, "the ground truth after the run")
    assert json.loads(truth["data"])["success"], (truth, [s["primitive"] for s in result["stages"]])


def test_camera_lost_mid_stage_zeroes_commands_and_ends_the_run(ros: Ros) -> None:
    _start(ros)
    ros.send_task()
    ros.grasp_steps(5)
    assert "success: True" in ros.service("/langservo_sim/test/camera_off")
    result = ros.result(30)
    assert result["reason"].startswith("camera lost"), result
    t_last = ros.topic("/camera/color/camera_info")[-1]["t"]  # the last frame's arrival (one info per frame)
    late = [r for r in ros.topic("/servo/command") if r["t"] > t_last + 0.5 + 0.1 and _moving(r)]
    assert not late, f"moving commands {late[0]['t'] - t_last:.2f} s after the last camera frame"
    moving = [r["t"] for r in ros.topic("/servo/command") if _moving(r)]
    print(f"last frame -> last moving command: {max(moving) - t_last:+.3f} s" if moving else "no motion")
    assert ros.procs["node"].poll() is None


def test_killed_node_trips_the_dead_man_within_0_3_s(ros: Ros) -> None:
    _start(ros)
    ros.send_task()
    ros.grasp_steps(3)
    ros.poll()
    start = len(ros.rows)
    ros.wait_for(lambda r: _moving(r) and ros.rows.index(r) >= start, 60, "a moving command")
    t_kill = time.time()
    ros.kill("node")
    time.sleep(2.0)
    states = [r for r in ros.topic("/joint_states")]
    # Commanded motion moves a joint 1e-3..1e-2 rad per state; the position motors' settling after a stop is
    # 1e-6 rad and less (measured), so 1e-4 rad tells motion from settling.
    changes = [(a["stamp"], b["stamp"]) for a, b in zip(states, states[1:])
               if max(abs(x - y) for x, y in zip(a["q"][:7], b["q"][:7])) > 1e-4]
    assert changes, "the arm never moved"
    last_before, _ = changes[-1]  # the last motion happened after this stamp
    assert last_before < t_kill + 0.3, f"the arm moved {last_before - t_kill:.2f} s after the node was killed"
    assert "dead-man" in ros.log("sim")


def test_malformed_images_are_logged_zero_the_command_and_do_not_crash(ros: Ros) -> None:
    # max_image_age 2 s: this tests the malformed-frame rule; a loaded machine's slow frames must not end the
    # run on the age rule first (the camera-lost test holds that one at 0.5 s).
    _start(ros, ["_image_width:=96", "_image_height:=96", "_max_image_age:=2.0"])
    t_start = time.time()
    for bad in (["mono16", "8", "8"], ["rgb8", "32", "24"]):
        ros.rows.clear()
        ros._offset = ros.record.stat().st_size
        ros.send_task()
        ros.grasp_steps(2)
        pub = ros.start("bad", [sys.executable, str(PROBE), "badimage", *bad])
        result = ros.result(60)
        ros.kill("bad", signal.SIGINT)
        assert result["reason"].startswith("malformed camera image"), result
        t_err = _first_logged(ros.log("node"), "malformed camera image", after=t_start)
        late = [r for r in ros.topic("/servo/command") if r["t"] > t_err + 0.1 and _moving(r)]
        assert not late, f"moving commands {late[0]['t'] - t_err:.2f} s after the malformed image was logged"
        assert pub.returncode is not None
        t_start = time.time()
    log = ros.log("node")
    assert "malformed camera image" in log and "mono16" in log and "expects 96x96" in log
    assert ros.procs["node"].poll() is None
    assert "no task ran" in ros.service("/langservo/cancel")


def test_compressed_camera_and_the_overlay_image(ros: Ros) -> None:
    # The node takes only sensor_msgs/CompressedImage (JPEG from the sim, as image_transport publishes it): servo
    # steps happen only if those frames arrive and decode. The overlay is drawn on the frame it is stamped with.
    _start(ros, ["_compressed:=true", "_max_image_age:=2.0"], record=("--overlay",))
    ros.send_task()
    ros.grasp_steps(3)
    overlays = [ros.tmp / f"record-overlay{k}.npz" for k in range(3)]
    ros.wait_for(lambda _r: all(p.exists() for p in overlays), 30, "three overlays with their camera frames")
    assert "/camera/color/image_raw/compressed" in ros.log("node")
    for path in overlays:
        with np.load(path) as z:
            overlay, frame = z["overlay"], z["frame"]
        scale = overlay.shape[0] // frame.shape[0]
        assert scale >= 1 and overlay.shape == (frame.shape[0] * scale, frame.shape[1] * scale, 3)
        # Pixel centres of the upscaled overlay against the raw frame: JPEG changes a pixel by a few levels, the
        # drawn masks, features and error text change many pixels by far more.
        drawn = np.abs(overlay[scale // 2::scale, scale // 2::scale].astype(int) - frame.astype(int)).max(axis=2) > 60
        assert 0.02 < drawn.mean() < 0.9, f"{path.name}: {drawn.mean():.3f} of the pixels drawn on"
    assert "cancelled the running task" in ros.service("/langservo/cancel")
    assert ros.result(30)["reason"].startswith("cancelled"), ros.rows[-5:]


PANDA_JOINTS = [f"panda_joint{k}" for k in range(1, 8)]


def test_joint_space_commands_move_the_arm_as_commanded(ros: Ros) -> None:
    # Float64MultiArray joint velocities (ros_control's JointGroupVelocityController) to the sim in joint space.
    _start(ros, ["_control_space:=joint", f"_joint_names:=[{','.join(PANDA_JOINTS)}]", "_max_image_age:=2.0"],
           ["_control_space:=joint", "_dead_man:=1.0", *FAULT_SIM], record=("--joint",))
    ros.send_task()
    ros.grasp_steps(8)
    assert "cancelled the running task" in ros.service("/langservo/cancel")
    ros.result(30)
    time.sleep(1.0)
    commands = ros.topic("/servo/command")
    assert commands and all(len(r["v"]) == 7 for r in commands)
    assert any(_moving(r) for r in commands), "no moving joint command"
    # What the arm did against what it was told: the commands held from each to the next, over the joints.
    commanded = np.zeros(7)
    for a, b in zip(commands, commands[1:]):
        commanded += np.asarray(a["v"]) * min(b["t"] - a["t"], 1.0)
    states = [r for r in ros.topic("/joint_states") if commands[0]["t"] <= r["t"] <= commands[-1]["t"] + 1.0]
    moved = np.asarray(states[-1]["q"][:7]) - np.asarray(states[0]["q"][:7])
    assert np.linalg.norm(moved - commanded) < 0.3 * np.linalg.norm(commanded), (moved, commanded)


def test_a_service_call_finds_the_motion_commanded_before_it_done(ros: Ros) -> None:
    # The gripper opened at the end of a descent must open where the descent ended: the sim runs the
    # commands sent before a service call, then the call (the gripper point is reported to the mm).
    ros.langservo("sim", "sim", SIM_ARGS)
    out = subprocess.run([sys.executable, str(PROBE), "move", "0.05", "0.6"], env=ros.env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr + ros.log("sim")[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    moved = float(np.linalg.norm(np.subtract(r["after"], r["before"])))
    assert abs(moved - r["commanded"]) < 0.1 * r["commanded"], r
