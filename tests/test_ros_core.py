"""The ROS-agnostic parts of langservo.ros: image conversion, the safety rules, parameters (no ROS needed)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from langservo.ros.bridge import BridgeRobot, BridgeTaskEnvironment, JointStates, LabelMasks, RobotLink
from langservo.ros.config import NodeConfig, SimRobotConfig, from_params
from langservo.ros.convert import (
    ImageFields,
    ImageFormatError,
    compressed_from_rgb,
    depth_from_fields,
    fields_from_array,
    rgb_from_compressed,
    rgb_from_fields,
)
from langservo.ros.safety import CommandChannel, DeadMan, Frame, FrameBuffer, RunFault


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_rgb8_bgr8_and_row_padding() -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (5, 7, 3), dtype=np.uint8)
    assert np.array_equal(rgb_from_fields(fields_from_array(rgb)), rgb)
    assert np.array_equal(rgb_from_fields(fields_from_array(rgb, "bgr8")), rgb)
    padded = np.zeros((5, 7 * 3 + 4), np.uint8)
    padded[:, :21] = rgb.reshape(5, 21)
    f = ImageFields(5, 7, "rgb8", 0, 25, padded.tobytes())
    assert np.array_equal(rgb_from_fields(f, expected=(7, 5)), rgb)


def test_depth_big_endian_and_millimetres() -> None:
    d = np.array([[0.25, 0.5], [1.0, 2.0]], np.float32)
    big = ImageFields(2, 2, "32FC1", 1, 8, d.astype(">f4").tobytes())
    assert np.allclose(depth_from_fields(big), d)
    mm = ImageFields(2, 2, "16UC1", 0, 4, (d * 1000).astype("<u2").tobytes())
    assert np.allclose(depth_from_fields(mm), d)


@pytest.mark.parametrize("fields, words", [
    (ImageFields(4, 4, "mono16", 0, 8, bytes(32)), "encoding 'mono16'"),
    (ImageFields(4, 4, "rgb8", 0, 12, bytes(20)), "need 48"),
    (ImageFields(4, 4, "rgb8", 0, 6, bytes(48)), "step 6 is shorter"),
])
def test_malformed_images_say_what_is_wrong(fields: ImageFields, words: str) -> None:
    with pytest.raises(ImageFormatError, match=words):
        rgb_from_fields(fields)


def test_wrong_size_and_bad_jpeg() -> None:
    with pytest.raises(ImageFormatError, match="expects 8x8"):
        rgb_from_fields(fields_from_array(np.zeros((4, 4, 3), np.uint8)), expected=(8, 8))
    with pytest.raises(ImageFormatError, match="does not decode"):
        rgb_from_compressed(b"not a jpeg", "jpeg")


def test_compressed_images_round_trip_as_image_transport_writes_them() -> None:
    rgb = np.zeros((24, 32, 3), np.uint8)
    rgb[4:12, 6:20] = (200, 30, 10)  # a red block: channel order survives the BGR encoding
    data, fmt = compressed_from_rgb(rgb, "png")
    assert fmt == "rgb8; png compressed bgr8" and np.array_equal(rgb_from_compressed(data, fmt), rgb)
    data, fmt = compressed_from_rgb(rgb, "jpeg")
    assert fmt.startswith("rgb8; jpeg")
    back = rgb_from_compressed(data, fmt).astype(int)  # lossy (chroma at edges), but the same picture
    assert np.abs(back[8, 13] - rgb[8, 13]).max() < 20 and np.abs(back - rgb).mean() < 8
    with pytest.raises(ValueError, match="compressed format"):
        compressed_from_rgb(rgb, "webp")
    with pytest.raises(ValueError, match="compressed_format"):
        SimRobotConfig(compressed_format="bmp")


def _channel(clock: Clock, sent: list) -> tuple[CommandChannel, FrameBuffer]:
    frames = FrameBuffer(clock)
    ch = CommandChannel(np.array([0.1, 0.1]), frames, sent.append, max_image_age=0.5, log=lambda _m: None)
    return ch, frames


def test_channel_clips_and_stops_on_a_stale_camera() -> None:
    clock, sent = Clock(), []
    ch, frames = _channel(clock, sent)
    frames.put(Frame(np.zeros((2, 2, 3), np.uint8), 0.0, clock()))
    assert np.allclose(ch.set(np.array([1.0, -0.05])), [0.1, -0.05])
    assert np.allclose(ch.tick(), [0.1, -0.05])
    clock.t += 0.6  # the newest frame is now older than max_image_age
    assert np.allclose(ch.tick(), 0)
    assert ch.fault is not None and ch.fault.startswith("camera lost")
    with pytest.raises(RunFault, match="camera lost"):
        ch.set(np.array([0.01, 0.0]))
    assert np.allclose(sent[-1], 0)
    ch.clear()
    frames.put(Frame(np.zeros((2, 2, 3), np.uint8), 0.0, clock()))
    assert np.allclose(ch.set(np.array([0.01, 0.0])), [0.01, 0.0])


def test_channel_refuses_non_finite_commands() -> None:
    ch, _ = _channel(Clock(), [])
    with pytest.raises(ValueError, match="non-finite"):
        ch.set(np.array([np.nan, 0.0]))


def test_frame_wait_needs_a_frame_taken_after_the_motion() -> None:
    clock = Clock()
    frames = FrameBuffer(clock)
    frames.put(Frame(np.zeros((2, 2, 3), np.uint8), stamp=5.0, received=clock()))
    assert frames.wait_after(clock(), 0.01, stamp_after=6.0) is None
    assert frames.wait_after(clock(), 0.01, stamp_after=5.0) is not None


def test_dead_man_stops_a_stale_command_and_times_by_stamps() -> None:
    clock = Clock()
    dm = DeadMan(2, timeout=0.2, clock=clock)
    dm.receive(np.array([0.1, 0.0]), sent=100.0)
    clock.t = 101.0
    pieces = dm.segments(100.0, 101.0)
    assert len(pieces) == 1 and np.isclose(pieces[0][1], 0.2)  # only 0.2 s of motion after the last command
    assert dm.tripped


def test_dead_man_makes_up_a_late_command() -> None:
    clock = Clock()
    dm = DeadMan(1, timeout=0.2, clock=clock)
    dm.receive(np.zeros(1), sent=100.0)
    clock.t = 100.3
    assert sum(v[0] * dt for v, dt in dm.segments(100.0, 100.3)) == 0.0
    dm.receive(np.array([0.1]), sent=100.2)  # stamped before the receiver's last step: 0.1 s missed
    clock.t = 100.35
    moved = sum(v[0] * dt for v, dt in dm.segments(100.3, 100.35))
    assert np.isclose(moved, 0.1 * 0.15)  # the missed 0.1 s and the 0.05 s now


def test_node_parameters_refuse_oracle_without_the_test_hook() -> None:
    with pytest.raises(ValueError, match="tests only"):
        NodeConfig(perception="oracle", masks_topic="/m", masks_legend_topic="/l")
    with pytest.raises(ValueError, match="joint_names"):
        NodeConfig(control_space="joint")
    cfg = from_params(NodeConfig, lambda n, d: {"control_rate": "30", "grasp_point": [0, 0.05, 0.1]}.get(n, d))
    assert cfg.control_rate == 30.0 and cfg.grasp_point == (0, 0.05, 0.1)
    assert SimRobotConfig().dead_man == 0.2


def test_label_masks_know_when_a_frames_mask_will_not_come() -> None:
    masks = LabelMasks()
    masks.put(1.0, np.zeros((2, 2), np.uint8))
    assert masks.wait_for(1.0, timeout=0.0)
    t0 = time.monotonic()
    assert not masks.wait_for(0.5, timeout=5.0)  # a later frame's mask came without it: no waiting
    assert not masks.wait_for(3.0, timeout=0.05)  # nothing newer: given up after the timeout
    assert time.monotonic() - t0 < 1.0


def test_oracle_environment_skips_a_frame_whose_mask_was_lost() -> None:
    """A node that has just subscribed misses the masks of the first frames: the next frame is used."""
    cfg = NodeConfig(perception="oracle", test_oracle=True, masks_topic="/m", masks_legend_topic="/l")
    frames, masks = FrameBuffer(), LabelMasks()
    ch = CommandChannel(np.array([0.1, 0.1]), frames, lambda _v: None, max_image_age=5.0, log=lambda _m: None)
    robot = BridgeRobot(cfg, ch, JointStates(), RobotLink(gripper=lambda _c: (True, "")))
    env = BridgeTaskEnvironment(cfg, robot, frames, masks)
    masks.set_legend({"the lemon": 0})
    frames.put(Frame(np.zeros((2, 2, 3), np.uint8), 1.0, time.monotonic()))  # its mask never comes

    def later() -> None:
        time.sleep(0.1)
        masks.put(2.0, np.ones((2, 2), np.uint8))
        frames.put(Frame(np.full((2, 2, 3), 7, np.uint8), 2.0, time.monotonic()))

    threading.Thread(target=later, daemon=True).start()
    assert int(env.camera_image()[0, 0, 0]) == 7 and env.frame is not None and env.frame.stamp == 2.0
    assert env.mask("the lemon").all()
