"""Tests of UIBVS under measurement noise and near the image border (langservo.control.noise, .view)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from langservo.control import ImageWindow, NoiseHandling, ServoStatus, UIBVS, UIBVSConfig, ViewKeeping
from langservo.control.camera import rotation_from_rotvec
from langservo.control.monitor import ServoMonitor
from langservo.control.noise import ErrorFilter, NoiseEstimator, broyden_weight
from langservo.control.plant import FreeFlyingCameraPlant, LinearPlant, point_errors_measure
from langservo.control.scenarios import FourPointStartConfig, random_four_point_plant
from langservo.control.uibvs import _Run
from langservo.control.view import border_push, inside_scale, outside

TOL2 = np.full(8, 2.0)


def _monitor(noise: NoiseHandling | None, stall_steps: int = 40) -> ServoMonitor:
    return ServoMonitor(np.full(8, 2.0), settle_steps=3, divergence_steps=10, divergence_margin=1.0,
                        max_lost_frames=10, stall_steps=stall_steps, noise=noise)


def _feed(monitor: ServoMonitor, frames: np.ndarray, sigma: float) -> tuple[ServoStatus | None, int]:
    for k, e in enumerate(frames):
        status = monitor.on_error(e, sigma, e)
        if status is not None:
            return status, k + 1
    return None, len(frames)


def test_noise_at_the_goal_settles_instead_of_stalling():
    # At the goal (true error 0.5 px) with 2 px noise on a 2 px tolerance, some row is out of tolerance
    # in nearly every frame: a noise-blind monitor stalls; one that knows the noise floor settles.
    rng = np.random.default_rng(0)
    frames = 0.5 + rng.normal(0.0, 2.0, size=(200, 8))
    status, frames_used = _feed(_monitor(NoiseHandling()), frames, sigma=1.0)
    assert status == ServoStatus.SETTLED and frames_used <= 2 * NoiseHandling().floor_frames
    assert _feed(_monitor(None), frames, sigma=0.0)[0] == ServoStatus.STALLED


def test_an_error_that_stays_put_above_the_noise_floor_is_a_stall():
    # 6 px on one row (three tolerances) with 1 px noise: the mean says it is no noise, so no settling.
    rng = np.random.default_rng(1)
    frames = rng.normal(0.0, 1.0, size=(200, 8))
    frames[:, 3] += 6.0
    assert _feed(_monitor(NoiseHandling()), frames, sigma=0.5)[0] == ServoStatus.STALLED


def test_noise_is_estimated_from_the_frames():
    rng = np.random.default_rng(2)
    tol = np.full(8, 2.0)
    est = NoiseEstimator(NoiseHandling(), tol)
    assert est.sigma() == 0.0  # nothing seen yet: taken as noise-free
    jac_dq = rng.normal(0.0, 5.0, size=(30, 8))  # the motion's predicted change, known exactly
    for change in jac_dq:
        est.observe(change + rng.normal(0.0, 1.0, 8) - rng.normal(0.0, 1.0, 8), change)
    assert est.sigma() == pytest.approx(0.5, rel=0.25)  # 1 px on a 2 px tolerance
    assert NoiseEstimator(NoiseHandling(noise_std=0.7), tol).sigma() == 0.7  # or configured
    est.observe_still([np.ones(8), np.ones(8)])  # frames held still alike: a noise-free measurement
    assert est.sigma() == 0.0


def test_a_noise_free_plant_runs_as_without_noise_handling():
    # Frames held still are identical, so the estimate is 0 and every command is the noise-blind one.
    plants = [LinearPlant(np.random.default_rng(7).normal(0, 100, (3, 4)), np.array([30.0, -20.0, 10.0]))
              for _ in range(2)]
    on = UIBVS(UIBVSConfig()).run(plants[0], plants[0].measure, np.ones(3))
    off = UIBVS(UIBVSConfig(noise=None)).run(plants[1], plants[1].measure, np.ones(3))
    assert on.converged and on.iterations == off.iterations
    assert all(np.array_equal(a.command, b.command) for a, b in zip(on.history, off.history))


def test_filter_averages_noise_and_passes_real_changes():
    rng = np.random.default_rng(3)
    tol = np.full(8, 2.0)
    filt = ErrorFilter(NoiseHandling(), tol)
    truth = np.full(8, 1.0)
    out = np.array([filt.update(truth + rng.normal(0.0, 2.0, 8), np.zeros(8), sigma=1.0) for _ in range(400)])
    assert np.std(out[50:] - truth) < 0.6 * 2.0  # well under the raw 2 px
    jumped = filt.update(truth + 40.0, np.zeros(8), sigma=1.0)  # 20 tolerances: no noise
    assert np.all(jumped > truth + 38.0)
    clean = ErrorFilter(NoiseHandling(), tol)
    assert np.array_equal(clean.update(truth, np.zeros(8), 0.0), truth)  # no noise: no filtering


def test_broyden_weight_damps_motions_lost_in_the_noise():
    tol = np.ones(4)
    assert broyden_weight(np.full(4, 10.0), np.full(4, 10.0), tol, sigma=0.0) == 1.0
    assert broyden_weight(np.full(4, 10.0), np.full(4, 10.0), tol, sigma=1.0) > 0.9
    assert broyden_weight(np.full(4, 0.3), np.full(4, 0.5), tol, sigma=1.0) < 0.1
    # J takes the motion for a null one, but the error moved far beyond the noise: learn from it.
    assert broyden_weight(np.zeros(4), np.full(4, 10.0), tol, sigma=1.0) > 0.8


def test_broyden_under_noise_keeps_the_jacobian_near_the_truth():
    # Small steps (~0.5 px per row) against 1 px noise, the rows' gate at one tolerance: a noise-blind
    # update picks the rows the noise moved and random-walks J; the noise-aware one stays put.
    drift = {}
    for noise in (None, NoiseHandling(noise_std=0.5)):
        rng = np.random.default_rng(4)
        true = rng.normal(0.0, 100.0, size=(8, 6))
        plant = LinearPlant(true, np.zeros(8), velocity_limits=np.full(6, 1.0), noise=1.0,
                            rng=np.random.default_rng(5))
        run = _Run(UIBVSConfig(noise=noise, broyden_min_change=1.0), plant, plant.measure, np.full(8, 2.0), None)
        run.jacobian = true.copy()
        e_last = plant.measure()
        for _ in range(300):
            dq = rng.normal(0.0, 0.002, 6)
            plant.command_velocity(dq / 0.1, 0.1)
            e = plant.measure()
            run.update(dq, e - e_last)
            e_last = e
        drift[noise is not None] = np.linalg.norm(run.jacobian - true) / np.linalg.norm(true)
    assert drift[False] > 0.5 and drift[True] < 0.05


def test_border_push_and_step_limit_keep_points_inside():
    window = ImageWindow.for_points(np.array([100.0, 100.0, 200.0, 200.0]), 300, 300)
    keep = ViewKeeping(margin_px=20.0, weight=1.0, hard_margin_px=2.0)
    e = np.array([-95.0, 0.0, 0.0, 0.0])  # point 1 at u = 5: 15 px into the left band
    pushed = border_push(e, window, keep)
    assert pushed[0] == pytest.approx(-110.0) and np.array_equal(pushed[1:], e[1:])  # drive u right
    assert inside_scale(e, np.array([-10.0, 0.0, 0.0, 0.0]), window, keep) == pytest.approx(0.3)
    assert inside_scale(e, np.array([10.0, 0.0, 0.0, 0.0]), window, keep) == 1.0  # inward is free
    assert outside(np.array([-101.0, 0.0, 0.0, 0.0]), window) and not outside(e, window)
    with pytest.raises(ValueError, match="offset"):
        UIBVS().run(LinearPlant(np.eye(3), np.ones(3)), lambda: np.ones(3), np.ones(3),
                    view=ImageWindow.for_points(np.zeros(4), 10, 10))


def test_features_stay_in_view_and_leaving_it_is_reported():
    # A start rolled by 86 degrees (found by a search): the exploratory Jacobian's transient carries a
    # point out of the image. Unaware of the image, the run ends "target_lost"; given the window it
    # says "left_view"; with a wider border band the features stay in and the run converges.
    cfg = FourPointStartConfig()
    goal = cfg.goal_pixels()
    window = ImageWindow.for_points(goal, cfg.image_size, cfg.image_size)
    outcomes = []
    for view, keeping in ((None, ViewKeeping()), (window, ViewKeeping()), (window, ViewKeeping(margin_px=30.0))):
        plant = FreeFlyingCameraPlant(cfg.intrinsics(), cfg.points(), rotation=rotation_from_rotvec(
            np.radians([-5.6, 2.3, -86.5])), position=np.array([0.058, 0.052, 0.019]))
        result = UIBVS(UIBVSConfig(noise=None, view=keeping)).run(plant, point_errors_measure(plant, goal), TOL2,
                                                                  view=view)
        outcomes.append((result.reason, plant.last_miss, any(r.lost for r in result.history)))
    assert outcomes[0] == (ServoStatus.TARGET_LOST, "left_view", True)
    assert outcomes[1] == (ServoStatus.LEFT_VIEW, "left_view", True)
    assert outcomes[2] == (ServoStatus.CONVERGED, None, False)


def test_four_point_plant_sees_the_goal_and_says_why_a_frame_is_missing():
    cfg = FourPointStartConfig()
    plant = FreeFlyingCameraPlant(cfg.intrinsics(), cfg.points())
    assert np.allclose(point_errors_measure(plant, cfg.goal_pixels())(), 0.0)
    assert np.allclose(cfg.goal_pixels().reshape(-1, 2).mean(axis=0), 168.0)
    plant.command_velocity(np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0]), 0.6)  # turn away
    assert plant.observe() is None and plant.last_miss == "left_view"
    with pytest.raises(ValueError, match="goal_px"):
        point_errors_measure(plant, np.zeros(6))


def test_four_point_servo_under_noise_converges_in_few_steps():
    # 12 starts each at 0 and 1 px: all converge, and noise costs at most half as many steps again.
    cfg = FourPointStartConfig()
    goal = cfg.goal_pixels()
    window = ImageWindow.for_points(goal, cfg.image_size, cfg.image_size)
    steps = {}
    for noise in (0.0, 1.0):
        runs = []
        for i in range(12):
            plant = random_four_point_plant(np.random.default_rng(i), cfg, noise_px=noise,
                                            noise_rng=np.random.default_rng(100 + i))
            runs.append(UIBVS().run(plant, point_errors_measure(plant, goal), TOL2, view=window))
            true = plant.true_projections().reshape(-1) - goal
            assert runs[-1].converged and np.max(np.abs(true)) < 2.0 * 2.0
        steps[noise] = np.median([r.iterations for r in runs])
    assert steps[1.0] <= 1.5 * steps[0.0]


def test_noise_handling_settings_are_checked():
    with pytest.raises(ValueError, match="noise_std"):
        NoiseHandling(noise_std=-1.0)
    with pytest.raises(ValueError, match="min_filter_gain"):
        NoiseHandling(min_filter_gain=0.0)
    with pytest.raises(ValueError, match="margin"):
        ViewKeeping(margin_px=1.0, hard_margin_px=2.0)


def test_without_noise_handling_the_loop_is_the_noise_blind_one():
    # noise=None (the pipeline's PANDA_SERVO): same commands as a configuration that never filters.
    plant_a = LinearPlant(np.random.default_rng(6).normal(0, 100, (3, 4)), np.array([30.0, -20.0, 10.0]), noise=0.5)
    plant_b = LinearPlant(plant_a.jacobian, plant_a.error0, noise=0.5)
    off = UIBVS(UIBVSConfig(noise=None)).run(plant_a, plant_a.measure, np.ones(3))
    inert = NoiseHandling(noise_std=0.0, floor_frames=10_000, broyden_snr=0.0)
    same = UIBVS(UIBVSConfig(noise=inert)).run(plant_b, plant_b.measure, np.ones(3))
    assert off.reason == same.reason and off.iterations == same.iterations
    assert all(np.array_equal(a.command, b.command) for a, b in zip(off.history, same.history))


def test_the_pipeline_servo_has_no_noise_handling():
    # The simulator suite's controller is unchanged by noise handling: PANDA_SERVO turns it off.
    from langservo.pipeline.runner import PANDA_SERVO

    assert PANDA_SERVO.noise is None
    assert dataclasses.replace(PANDA_SERVO, noise=NoiseHandling()).noise is not None
