"""The background front-end: a slow segmenter, KLT tracking in between, latency compensation."""

import time

import numpy as np
import pytest

from langservo.perception import OraclePerception
from langservo.perception.background import BackgroundConfig, BackgroundPerception, region_iou
from langservo.perception.latency import SimulatedLatency, ThreadScheduler, WaitingPerception, check_latency

SIZE = 128
RADIUS = 14
DT = 0.1  # s per frame, as the servo loop's


def _scene(centre: tuple[float, float], size: int = SIZE, texture_seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A textured disc at `centre` (u, v) on a still textured background; the disc alone has blue 255.
    The disc's texture moves with it (drawn in the disc's own coordinates)."""
    rng = np.random.default_rng(texture_seed)
    background = rng.integers(40, 120, size=(size // 8, size // 8, 2), dtype=np.uint8)
    image = np.zeros((size, size, 3), np.uint8)
    image[..., :2] = np.kron(background, np.ones((8, 8, 1), np.uint8))
    vv, uu = np.mgrid[0:size, 0:size]
    du, dv = uu - centre[0], vv - centre[1]
    disc = du**2 + dv**2 < RADIUS**2
    cells = np.random.default_rng(99).integers(60, 255, size=(8, 8))
    pattern = cells[((dv + 16) // 4).clip(0, 7).astype(int), ((du + 16) // 4).clip(0, 7).astype(int)]
    image[disc, 0] = pattern[disc]
    image[disc, 1] = 255 - pattern[disc]
    image[disc, 2] = 255
    return image, disc


class BlueSegmenter:
    """A fake slow segmenter: the true mask of the frame it is given (its blue pixels)."""

    name = "fake"

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s, self.calls = delay_s, 0

    def reset(self) -> None:
        return None

    def saliency(self, image, prompts):
        self.calls += 1
        if self.delay_s:
            time.sleep(self.delay_s)
        return np.stack([(image[..., 2] > 128).astype(np.float32) for _ in prompts])


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += seconds


def _centroid(region: np.ndarray) -> np.ndarray:
    vv, uu = np.nonzero(region)
    return np.array([uu.mean(), vv.mean()])


def _path(k: int) -> tuple[float, float]:
    return 30.0 + 2.0 * k, 40.0 + 1.0 * k


def _run(perception, clock, frames, path=_path):
    """Frames 0..frames-1 with the disc on `path`; returns (maps, truths) per frame."""
    out, truths = [], []
    for k in range(frames):
        image, truth = _scene(path(k))
        out.append(perception.saliency(image, ["the disc"])[0])
        truths.append(truth)
        clock.advance(DT)
    return out, truths


def test_latency_compensation_brings_the_result_to_the_current_frame():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(1.0, clock, clock.advance))
    maps, truths = _run(perception, clock, 36)
    log = perception.stage_log()
    assert log["lost_frames"] == 0 and log["waits"] == 1 and len(log["results"]) >= 3
    delivered = [r for r in log["results"] if r["frames_compensated"] > 0]
    assert delivered and all(r["latency_s"] == pytest.approx(1.0) for r in delivered)
    errors, stale = [], []
    for r in delivered:
        k = r["used_at_frame"]
        truth_now = _centroid(truths[k])
        errors.append(np.linalg.norm(_centroid(maps[k] >= 0.5) - truth_now))
        stale.append(np.linalg.norm(_centroid(truths[r["frame"]]) - truth_now))  # the result as computed
    assert np.mean(stale) > 15.0  # 10 frames at (2, 1) px per frame
    assert np.mean(errors) < 0.15 * np.mean(stale), (errors, stale)
    tracked = [np.linalg.norm(_centroid(m >= 0.5) - _centroid(t)) for m, t in zip(maps, truths)]
    assert max(tracked) < 3.0  # between results too


def test_zero_latency_gives_the_segmenters_own_maps():
    clock = FakeClock()
    segmenter = BlueSegmenter()
    perception = BackgroundPerception(segmenter, SimulatedLatency(0.0, clock, clock.advance))
    maps, truths = _run(perception, clock, 6)
    assert segmenter.calls == 6
    assert all(np.array_equal(m >= 0.5, t) for m, t in zip(maps, truths))


def test_a_disagreeing_result_reseeds_the_track():
    clock = FakeClock()

    class Switching(BlueSegmenter):
        def saliency(self, image, prompts):  # from the third call on: a region elsewhere
            self.calls += 1
            mask = image[..., 2] > 128 if self.calls < 3 else _scene((95.0, 95.0))[1]
            return mask[None].astype(np.float32)

    perception = BackgroundPerception(Switching(), SimulatedLatency(0.5, clock, clock.advance))
    maps, _ = _run(perception, clock, 20, path=lambda k: (40.0, 40.0))
    log = perception.stage_log()
    assert log["disagreements"] >= 1
    assert min(v for r in log["results"] for v in r["iou_with_track"].values()) < 0.3
    last = maps[-1] >= 0.5
    assert region_iou(last, _scene((95.0, 95.0))[1]) > 0.8


def test_a_lost_track_returns_empty_maps_until_the_next_result():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(1.0, clock, clock.advance),
                                      BackgroundConfig(wait_when_lost=False))
    image, truth = _scene((50.0, 50.0))
    assert region_iou(perception.saliency(image, ["the disc"])[0] >= 0.5, truth) > 0.9
    clock.advance(DT)
    perception.saliency(image, ["the disc"])  # submits a job on this frame (ready at +1.0 s)
    clock.advance(DT)
    blank = np.full_like(image, 90)  # everything gone: the features are lost
    assert not perception.saliency(blank, ["the disc"]).any()
    for _ in range(5):
        clock.advance(DT)
        assert not perception.saliency(blank, ["the disc"]).any()
    assert perception.stage_log()["lost_frames"] == 6


def _retextured(centre: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The disc at `centre` with a texture of its own: KLT features from another frame are lost on it."""
    image, disc = _scene(centre)
    noise = np.random.default_rng(7).integers(0, 255, size=image.shape[:2])
    image[disc, 0] = noise[disc]
    image[disc, 1] = 255 - noise[disc]
    return image, disc


def test_a_lost_track_waits_for_a_result_when_the_segmenter_sees_the_target():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(1.0, clock, clock.advance))
    image, _ = _scene((50.0, 50.0))
    perception.saliency(image, ["the disc"])
    clock.advance(DT)
    perception.saliency(image, ["the disc"])  # a job on this frame, ready at +1.0 s
    clock.advance(DT)
    t0 = clock.t
    jumped, truth = _retextured((85.0, 80.0))
    region = perception.saliency(jumped, ["the disc"])[0] >= 0.5
    assert region_iou(region, truth) > 0.9  # the segmenter's own result on this frame
    log = perception.stage_log()
    assert log["lost_frames"] == 0 and log["waits"] == 2  # the first result, then this one
    assert clock.t - t0 == pytest.approx(0.9 + 1.0)  # the running job's rest, then a job on this frame


def test_a_target_the_segmenter_does_not_find_is_not_waited_for_again():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(1.0, clock, clock.advance))
    image, _ = _scene((50.0, 50.0))
    perception.saliency(image, ["the disc"])
    blank = np.full_like(image, 90)
    for _ in range(6):
        clock.advance(DT)
        assert not perception.saliency(blank, ["the disc"]).any()
    log = perception.stage_log()
    assert log["waits"] == 2 and log["lost_frames"] == 6  # one wait brought an empty result: no more


def test_a_partial_result_is_doubted_once():
    clock = FakeClock()

    class Halving(BlueSegmenter):
        def saliency(self, image, prompts):  # from the third call on: the disc's left half only
            self.calls += 1
            mask = image[..., 2] > 128
            if self.calls >= 3:
                mask[:, 40:] = False
            return mask[None].astype(np.float32)

    perception = BackgroundPerception(Halving(), SimulatedLatency(0.5, clock, clock.advance))
    maps, truths = _run(perception, clock, 20, path=lambda k: (40.0, 40.0))
    log = perception.stage_log()
    doubted = [r for r in log["results"] if r.get("doubted")]
    assert log["doubted"] == 1 and len(doubted) == 1
    k = doubted[0]["used_at_frame"]
    assert region_iou(maps[k] >= 0.5, truths[k]) > 0.9  # the track stood
    assert maps[-1][:, 40:].max() < 0.5  # the next result, half again, replaced it


def _trace(seed_shift: float):
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(0.7, clock, clock.advance))
    maps, _ = _run(perception, clock, 25, path=lambda k: (30.0 + seed_shift * k, 50.0 + np.sin(k / 3) * 6))
    log = perception.stage_log()
    for r in log["results"]:
        r.pop("compute_s")  # wall time: the only part that depends on this machine
    return maps, log


def test_simulated_latency_is_deterministic():
    maps_a, log_a = _trace(2.5)
    maps_b, log_b = _trace(2.5)
    assert log_a == log_b
    assert all(np.array_equal(a, b) for a, b in zip(maps_a, maps_b))


def test_reset_forgets_tracks_and_pending_results():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(1.0, clock, clock.advance))
    _run(perception, clock, 4)
    perception.reset()
    log = perception.stage_log()
    assert log["frames"] == 0 and log["results"] == [] and not perception.scheduler.busy()


def test_new_prompt_waits_for_its_first_result():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(2.0, clock, clock.advance))
    image, truth = _scene((60.0, 60.0))
    maps = perception.saliency(image, ["the disc", "the other"])
    assert clock.t == pytest.approx(2.0)  # the robot stood still for one latency
    assert all(region_iou(m >= 0.5, truth) > 0.9 for m in maps)


def test_thread_scheduler_runs_the_segmenter_in_the_background():
    segmenter = BlueSegmenter(delay_s=0.05)
    scheduler = ThreadScheduler()
    perception = BackgroundPerception(segmenter, scheduler)
    try:
        for k in range(30):
            image, truth = _scene(_path(k))
            region = perception.saliency(image, ["the disc"])[0] >= 0.5
            assert region_iou(region, truth) > 0.7, k
            time.sleep(0.01)
    finally:
        perception.close()
    log = perception.stage_log()
    # Fewer results than frames: the loop went on while the segmenter worked.
    assert log["scheduler"] == "thread" and 2 <= len(log["results"]) < 30 and log["waits"] == 1
    assert all(r["compute_s"] >= 0.05 for r in log["results"])


def test_waiting_perception_lets_the_latency_pass_each_frame():
    clock = FakeClock()
    image, truth = _scene((50.0, 50.0))
    waiting = WaitingPerception(BlueSegmenter(), 2.0, clock.advance)
    for _ in range(3):
        assert np.array_equal(waiting.saliency(image, ["the disc"])[0] >= 0.5, truth)
    assert clock.t == pytest.approx(6.0)
    assert waiting.stage_log()["wait_s"] == pytest.approx(6.0) and waiting.name == "fake"


def test_oracle_job_reads_the_mask_of_the_frame_it_was_given():
    masks = [np.eye(8, dtype=bool), ~np.eye(8, dtype=bool)]
    current = {"k": 0}
    oracle = OraclePerception(lambda phrase: masks[current["k"]])
    job = oracle.job(np.zeros((8, 8, 3), np.uint8), ["x"])
    current["k"] = 1  # the next frame is rendered before the job is used
    assert np.array_equal(job()[0] > 0.5, masks[0])


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_latency_is_validated(bad):
    with pytest.raises(ValueError, match="latency"):
        check_latency(bad)


def test_config_is_validated():
    with pytest.raises(ValueError, match="reseed_iou"):
        BackgroundConfig(reseed_iou=1.5)
    with pytest.raises(ValueError, match="seed_margin_px"):
        BackgroundConfig(seed_margin_px=-1)
    with pytest.raises(ValueError, match="partial_area_ratio"):
        BackgroundConfig(partial_area_ratio=1.0)


def test_thread_scheduler_runs_the_model_nicer_than_the_loop():
    import os
    import threading

    if not hasattr(os, "getpriority"):
        pytest.skip("no per-thread priorities on this platform")
    here = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    scheduler = ThreadScheduler(nice=5)
    try:
        scheduler.submit(lambda: np.array([os.getpriority(os.PRIO_PROCESS, threading.get_native_id())]), 0, ["x"])
        worker = int(scheduler.wait().maps[0])
    finally:
        scheduler.close()
    assert worker == min(19, here + 5)
    with pytest.raises(ValueError, match="nice"):
        ThreadScheduler(nice=-1)


def test_a_result_replacing_a_tracked_region_is_flagged_and_latency_zero_never_is():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(0.5, clock, clock.advance))
    flags = []
    for k in range(12):
        perception.saliency(_scene(_path(k))[0], ["the disc"])
        flags.append(perception.replaced)
        clock.advance(DT)
    delivered = {r["used_at_frame"] for r in perception.stage_log()["results"] if r["frames_compensated"] > 0}
    assert delivered and {k for k, f in enumerate(flags) if f} == delivered
    zero = BackgroundPerception(BlueSegmenter(), SimulatedLatency(0.0, clock, clock.advance))
    for k in range(5):
        zero.saliency(_scene(_path(k))[0], ["the disc"])
        assert not zero.replaced and not zero.tracked


def test_features_on_what_moves_with_the_camera_are_dropped_and_not_seeded():
    clock = FakeClock()
    perception = BackgroundPerception(BlueSegmenter(), SimulatedLatency(1.0, clock, clock.advance))
    _run(perception, clock, 3, path=lambda k: (50.0, 50.0))
    track = perception._tracks["the disc"]
    static = np.zeros((SIZE, SIZE), bool)
    static[:, :50] = True  # the disc's left half stands for a carried object in front of it
    before = track.alive & (track.points[:, 0] < 50 - 3)
    assert before.any()
    perception.set_static(static)
    assert not (track.alive & (track.points[:, 0] < 50 + 3)).any()  # dropped, with the margin
    assert track.alive.any()
    _run(perception, clock, 12, path=lambda k: (50.0, 50.0))  # the next results seed new tracks
    fresh = perception._tracks["the disc"]
    assert fresh is not track and len(fresh.points0) and (fresh.points0[:, 0] >= 50 + 3 - 0.5).all()
    perception.set_static(None)
    perception.reset()
    assert perception._static is None
