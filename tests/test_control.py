"""Tests of langservo.control: Broyden, limits, lost targets, failure reasons, waypoint mode, IBVS."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from langservo.control import (
    AdaptiveGain,
    CalibratedIBVS,
    CameraIntrinsics,
    ServoStatus,
    UIBVS,
    UIBVSConfig,
    WaypointConfig,
    WaypointServo,
    broyden_update,
    damped_pinv,
    line_interaction_matrix,
    line_parameters,
    plane_through_line,
    plot_history,
    point_interaction_matrix,
)
from langservo.control.explore import ExploreLimits, explore_jacobian
from langservo.control.jacobian import moving_rows
from langservo.control.plant import (
    FreeFlyingCameraPlant,
    LinearPlant,
    PlanarArmPlant,
    segment_ibvs_measure,
    segment_measure,
)
from langservo.control.scenarios import SegmentStartConfig, random_segment_plant
from langservo.robot import Robot

TOL3 = np.array([1.0, 1.0, 0.01])


def _linear(m: int = 3, n: int = 4, seed: int = 0, **kwargs) -> LinearPlant:
    rng = np.random.default_rng(seed)
    jac = rng.normal(0, 100, size=(m, n))
    return LinearPlant(jac, rng.uniform(-60, 60, size=m), **kwargs)


def test_plants_implement_the_robot_protocol():
    intr = CameraIntrinsics.from_fov(64, 64)
    assert isinstance(FreeFlyingCameraPlant(intr, np.array([[0, 0, 1.0]])), Robot)
    assert isinstance(PlanarArmPlant(intr, np.array([[0.5, 0.2, 0.0]])), Robot)
    assert isinstance(_linear(), Robot)


def test_broyden_recovers_the_true_jacobian_of_a_linear_plant():
    rng = np.random.default_rng(1)
    true = rng.normal(size=(3, 5))
    jac = np.zeros((3, 5))
    for _ in range(300):
        dq = rng.normal(size=5)
        jac = broyden_update(jac, dq, true @ dq, alpha=1.0)
    np.testing.assert_allclose(jac, true, atol=1e-8)


def test_broyden_inside_the_loop_converges_to_the_true_jacobian():
    # Start the controller from a deliberately wrong J: explore a different plant, then servo this one.
    plant = _linear(m=2, n=2, seed=3)
    jac_true = plant.jacobian.copy()
    rng = np.random.default_rng(4)
    wrong = jac_true @ (np.eye(2) + 0.3 * rng.normal(size=(2, 2)))
    jac = wrong
    q_prev, e_prev = plant.positions(), plant.measure()
    for _ in range(60):
        plant.command_velocity(rng.normal(0, 0.3, size=2), 0.1)
        q, e = plant.positions(), plant.measure()
        jac = broyden_update(jac, q - q_prev, e - e_prev, alpha=0.5)
        q_prev, e_prev = q, e
    assert np.linalg.norm(jac - jac_true) < 1e-3 * np.linalg.norm(jac_true)
    assert np.linalg.norm(wrong - jac_true) > 0.1 * np.linalg.norm(jac_true)


@pytest.mark.parametrize("central", [False, True])
def test_exploration_measures_the_jacobian_and_returns_to_start(central):
    plant = _linear(seed=5)
    limits = ExploreLimits(np.full(4, 0.5), np.full(4, 0.01), 0.1)
    found = explore_jacobian(plant, plant.measure, plant.measure(), np.full(4, 0.03), limits, central, 1, 3)
    np.testing.assert_allclose(found.jacobian, plant.jacobian, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(plant.positions(), 0.0, atol=1e-12)
    for v, duration in plant.commands:  # exploration obeys the limits too
        assert np.all(np.abs(v) <= 0.5 + 1e-12) and np.all(np.abs(v) * duration <= 0.01 + 1e-12)


def test_damped_pinv_is_the_pseudo_inverse_without_damping():
    a = np.random.default_rng(0).normal(size=(3, 6))
    np.testing.assert_allclose(damped_pinv(a, 0.0), np.linalg.pinv(a), atol=1e-12)
    assert np.linalg.norm(damped_pinv(a, 0.5)) < np.linalg.norm(np.linalg.pinv(a))


def test_adaptive_gain_has_visp_limits():
    gain = AdaptiveGain(gain_zero=4.0, gain_inf=1.0, slope_zero=0.5)
    assert gain(0.0) == pytest.approx(4.0)
    assert gain(1e6) == pytest.approx(1.0)
    h = 1e-6
    assert (gain(h) - gain(0.0)) / h == pytest.approx(-0.5, rel=1e-4)


@pytest.mark.parametrize("servo", [UIBVS(UIBVSConfig(max_step=0.01, max_velocity=0.3)),
                                   WaypointServo(WaypointConfig(max_step=0.01, max_velocity=0.3))])
def test_commands_never_exceed_the_limits(servo):
    plant = _linear(seed=7, velocity_limits=[0.2, 0.5, 0.5, 0.1])
    result = servo.run(plant, plant.measure, np.full(3, 0.5))
    assert result.converged, result.reason
    vmax = np.minimum([0.2, 0.5, 0.5, 0.1], 0.3)
    for v, duration in plant.commands:
        assert np.all(np.abs(v) <= vmax + 1e-12)
        assert np.all(np.abs(v) * duration <= 0.01 + 1e-12)
    for rec in result.history:
        assert np.all(np.abs(rec.command) <= vmax + 1e-12)


def test_zero_command_while_lost_and_recovery():
    plant = _linear(seed=8)
    calls = {"n": 0}
    lost_frames = set(range(40, 46))  # after the exploration's frames

    def measure():
        calls["n"] += 1
        return None if calls["n"] in lost_frames else plant.measure()

    n_before: list[int] = []
    result = UIBVS(UIBVSConfig(gain=0.5)).run(plant, measure, np.full(3, 0.5),
                                             on_step=lambda r: n_before.append(len(plant.commands)))
    assert result.converged, result.reason
    lost = [r for r in result.history if r.lost]
    assert len(lost) == len(lost_frames)
    for rec in lost:
        assert np.all(rec.command == 0.0) and np.isnan(rec.error_norm)
        velocity, _ = plant.commands[n_before[rec.iteration] - 1]  # what the robot received that step
        assert np.all(velocity == 0.0)


def test_coasting_keeps_moving_while_lost_and_never_converges_on_it():
    # coast_lost: lost frames step on the predicted error instead of holding still; the target found
    # again, the servo converges on measurements.
    plant = _linear(seed=8)
    calls = {"n": 0}
    lost_frames = set(range(40, 46))

    def measure():
        calls["n"] += 1
        return None if calls["n"] in lost_frames else plant.measure()

    result = UIBVS(UIBVSConfig(gain=0.5, coast_lost=True)).run(plant, measure, np.full(3, 0.5))
    assert result.converged, result.reason
    lost = [r for r in result.history if r.lost]
    assert len(lost) == len(lost_frames) and all(np.any(r.command != 0.0) for r in lost)
    assert not result.history[-1].lost  # converged on a measured frame
    # Lost for good: coasting ends as target_lost after max_lost_frames, even where the prediction
    # reaches the goal meanwhile.
    plant = _linear(seed=9)
    calls["n"] = 0

    def measure_then_gone():
        calls["n"] += 1
        return plant.measure() if calls["n"] <= 30 else None

    cfg = UIBVSConfig(gain=1.0, max_lost_frames=40, coast_lost=True)
    result = UIBVS(cfg).run(plant, measure_then_gone, np.full(3, 0.5))
    assert result.reason == ServoStatus.TARGET_LOST and sum(r.lost for r in result.history) == 41


def test_failure_target_lost():
    plant = _linear(seed=9)
    calls = {"n": 0}

    def measure():
        calls["n"] += 1
        return plant.measure() if calls["n"] <= 30 else None

    result = UIBVS(UIBVSConfig(gain=0.2, max_lost_frames=5)).run(plant, measure, np.full(3, 0.5))
    assert result.reason == ServoStatus.TARGET_LOST and not result.converged
    assert sum(r.lost for r in result.history) == 6
    assert result.history[-1].lost


def test_failure_max_iterations():
    plant = _linear(seed=10)
    result = UIBVS(UIBVSConfig(max_iterations=3)).run(plant, plant.measure, np.full(3, 0.01))
    assert result.reason == "max_iterations" and result.iterations == 3


def test_failure_diverged_when_the_target_runs_away():
    # The target drifts faster than the (tightly limited) robot can follow: the error keeps growing.
    plant = _linear(seed=11, velocity_limits=[0.01] * 4, drift=np.array([300.0, -300.0, 200.0]))
    result = UIBVS(UIBVSConfig(divergence_steps=5)).run(plant, plant.measure, np.full(3, 0.5))
    assert result.reason == ServoStatus.DIVERGED
    norms = result.error_norms
    assert np.all(np.diff(norms[-5:]) > 0)


def test_divergence_reexplores_a_wrong_jacobian_first():
    # The first exploration sees one column with the wrong sign (the target's visible part changed while
    # exploring); afterwards the plant is what it is. The error grows along that joint until the run
    # re-explores, and then converges. With the option off it ends as "diverged".
    plant = _linear(m=3, n=3, seed=14)
    true = plant.jacobian.copy()
    lying = true.copy()
    lying[:, 0] *= -1.0
    calls = {"n": 0}

    def measure():
        calls["n"] += 1
        if calls["n"] <= 14:  # the first exploration's frames (base + central differences, 2 samples each)
            return plant.error0 + lying @ plant.positions()
        return plant.measure()

    # no Broyden updates: only a new exploration can mend the Jacobian
    cfg = UIBVSConfig(gain=0.5, divergence_steps=3, broyden_alpha=0.0, max_reestimations=1)
    result = UIBVS(cfg).run(plant, measure, np.full(3, 0.5))
    assert result.converged and result.reestimations == 1, result.reason
    plant, calls["n"] = _linear(m=3, n=3, seed=14), 0
    off = UIBVS(dataclasses.replace(cfg, reexplore_on_divergence=False)).run(plant, measure, np.full(3, 0.5))
    assert off.reason == ServoStatus.DIVERGED and off.reestimations == 0


def test_failure_singular_jacobian():
    # Two error components that move identically: no motion can separate them.
    jac = np.array([[100.0, 20.0, 0.0], [100.0, 20.0, 0.0]])
    plant = LinearPlant(jac, np.array([30.0, -30.0]))
    result = UIBVS(UIBVSConfig()).run(plant, plant.measure, np.full(2, 0.5))
    assert result.reason == ServoStatus.SINGULAR_JACOBIAN
    assert result.reestimations == UIBVSConfig().max_reestimations
    assert result.iterations == 0


def test_a_row_held_at_zero_is_not_a_singular_jacobian():
    # A rule holds one error at zero (a round target's par row): motion never changes it. The other two
    # rows are servoed; before, the zero row made cond(J) infinite and the stage ended at once.
    jac = np.array([[100.0, 20.0, 0.0], [-10.0, 80.0, 5.0], [0.0, 0.0, 0.0]])
    plant = LinearPlant(jac, np.array([30.0, -30.0, 0.0]))
    result = UIBVS(UIBVSConfig()).run(plant, plant.measure, np.array([0.5, 0.5, 0.01]))
    assert result.converged, result.reason
    assert result.reestimations == 0
    assert all(np.isfinite(step.jacobian_cond) for step in result.history)
    assert np.allclose(moving_rows(jac), jac[:2])
    assert moving_rows(np.zeros((2, 3))).shape == (0, 3)


def test_mismatched_tolerance_is_a_clear_error():
    plant = _linear()
    with pytest.raises(ValueError, match="tolerance has 2"):
        UIBVS().run(plant, plant.measure, np.full(2, 0.5))


def test_waypoint_mode_converges_on_the_planar_arm():
    intr = CameraIntrinsics.from_fov(160, 160)
    plant = PlanarArmPlant(intr, np.zeros((2, 3)))
    # Put a segment on the table under the camera, offset and rotated w.r.t. the image vertical.
    rot, t = plant.camera_pose()
    centre = t + rot @ np.array([0.05, -0.03, 0.0]) * 1.0
    centre[2] = 0.0
    d = rot @ np.array([np.sin(0.4), np.cos(0.4), 0.0])
    plant.points_world = np.stack([centre - 0.05 * d, centre + 0.05 * d])
    goal = np.array([80.0, 80.0])
    result = WaypointServo(WaypointConfig(explore_step=0.02)).run(plant, segment_measure(plant, goal), TOL3)
    assert result.converged, result.reason
    assert np.all(np.abs(result.final_error) <= TOL3)


def test_uibvs_joint_space_planar_arm_with_noise():
    intr = CameraIntrinsics.from_fov(200, 200)
    plant = PlanarArmPlant(intr, np.zeros((2, 3)), noise_px=0.3, drop_rate=0.1, rng=np.random.default_rng(2))
    rot, t = plant.camera_pose()
    centre = np.array([t[0], t[1], 0.0]) + rot @ np.array([-0.04, 0.05, 0.0])
    centre[2] = 0.0
    d = rot @ np.array([np.sin(-0.5), np.cos(-0.5), 0.0])
    plant.points_world = np.stack([centre - 0.08 * d, centre + 0.08 * d])
    result = UIBVS(UIBVSConfig(explore_step=0.02)).run(plant, segment_measure(plant, np.array([100.0, 100.0])),
                                                        np.array([1.0, 1.0, 0.02]))
    assert result.converged, result.reason
    true_px = plant.true_projections()
    assert np.linalg.norm(0.5 * (true_px[0] + true_px[1]) - 100.0) < 2.0


def _fd_check(intrinsics, plant_factory, feature, analytic, eps=1e-6):
    """Compare an analytic (K, 6) matrix against central differences of feature() over camera twists."""
    fd = np.zeros_like(analytic)
    for i in range(6):
        tw = np.zeros(6)
        tw[i] = eps
        p_plus, p_minus = plant_factory(), plant_factory()
        p_plus.command_velocity(tw, 1.0)
        p_minus.command_velocity(-tw, 1.0)
        fd[:, i] = (feature(p_plus) - feature(p_minus)) / (2 * eps)
    np.testing.assert_allclose(analytic, fd, rtol=1e-4, atol=1e-6)


def test_point_interaction_matrix_matches_finite_differences():
    intr = CameraIntrinsics.from_fov(320, 240)
    point = np.array([[0.12, -0.07, 0.8]])
    make = lambda: FreeFlyingCameraPlant(intr, point)  # noqa: E731
    norm = lambda p: intr.normalize(p.true_projections())[0]  # noqa: E731
    x, y = point[0, :2] / point[0, 2]
    _fd_check(intr, make, norm, point_interaction_matrix(x, y, point[0, 2]))


def test_line_interaction_matrix_matches_finite_differences():
    intr = CameraIntrinsics.from_fov(320, 240)
    p0, u = np.array([0.1, -0.05, 0.9]), np.array([0.3, 0.9, 0.2])
    u = u / np.linalg.norm(u)
    pts = np.stack([p0 - 0.1 * u, p0 + 0.1 * u])
    make = lambda: FreeFlyingCameraPlant(intr, pts)  # noqa: E731

    def feature(plant):
        xy = intr.normalize(plant.true_projections())
        return np.array(line_parameters(xy[0], xy[1]))

    rho, theta = feature(make())
    _fd_check(intr, make, feature, line_interaction_matrix(rho, theta, plane_through_line(p0, u)))


def test_segment_interaction_matrix_matches_finite_differences():
    plant0 = random_segment_plant(np.random.default_rng(3))
    pts, intr = plant0.points_world, plant0.intrinsics
    goal = np.array([intr.cx, intr.cy])
    make = lambda: FreeFlyingCameraPlant(intr, pts)  # noqa: E731
    _, analytic = segment_ibvs_measure(make(), goal)()
    _fd_check(intr, make, lambda p: segment_measure(p, goal)(), analytic)


def test_uibvs_and_ibvs_converge_on_random_starts():
    scenario = SegmentStartConfig()
    uibvs, ibvs = 0, 0
    for i in range(20):
        plant = random_segment_plant(np.random.default_rng(100 + i), scenario)
        goal = scenario.goal_point(plant.intrinsics)
        result = UIBVS().run(plant, segment_measure(plant, goal), TOL3)
        uibvs += result.converged
        if result.converged:
            assert np.all(np.abs(segment_measure(plant, goal)()) <= TOL3)
        plant = random_segment_plant(np.random.default_rng(100 + i), scenario)
        ibvs += CalibratedIBVS().run(plant, segment_ibvs_measure(plant, goal), TOL3).converged
    assert uibvs >= 19 and ibvs >= 19


def test_ibvs_refuses_joint_space_robots():
    plant = _linear()
    with pytest.raises(ValueError, match="Cartesian with 6 axes"):
        CalibratedIBVS().run(plant, lambda: None, np.ones(3))


def test_plot_history_writes_a_png(tmp_path):
    plant = random_segment_plant(np.random.default_rng(0))
    result = UIBVS().run(plant, segment_measure(plant, np.array([168.0, 168.0])), TOL3)
    out = plot_history(result.history, tmp_path / "h.png", parts=[("p2p", slice(0, 2)), ("par", slice(2, 3))])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="PNG"):
        plot_history(result.history, tmp_path / "h.jpg")


def test_adaptive_gain_in_the_loop_converges_and_reports_every_step():
    plant = _linear(seed=12)
    seen = []
    cfg = UIBVSConfig(adaptive_gain=AdaptiveGain(gain_zero=4.0, gain_inf=1.0, slope_zero=0.2))
    result = UIBVS(cfg).run(plant, plant.measure, np.full(3, 0.5), on_step=seen.append)
    assert result.converged, result.reason
    assert seen == result.history and result.iterations == len(seen)
    assert np.all(np.abs(plant.error()) <= 0.5)


def test_condition_guard_reverts_updates_and_asks_for_reestimation():
    from langservo.control.uibvs import _Run

    plant = LinearPlant(np.eye(2) * 100.0, np.array([10.0, 10.0]))
    cfg = UIBVSConfig(max_condition=100.0, max_rejected_updates=2, broyden_alpha=1.0)
    run = _Run(cfg, plant, plant.measure, np.ones(2), None)
    run.jacobian = np.eye(2) * 100.0
    good = run.jacobian.copy()
    # An observed change that says both errors move identically: the update would make J near-singular.
    dq, de = np.array([0.0, 0.1]), np.array([0.0, 0.0])
    assert run.update(dq, de) is True        # first rejection: keep going with the last good J
    np.testing.assert_array_equal(run.jacobian, good)
    assert run.update(dq, de) is False       # persistent: time to re-estimate
    np.testing.assert_array_equal(run.jacobian, good)
    assert run.update(np.array([0.1, 0.0]), np.array([11.0, 0.0])) is True  # a sane update is applied
    assert run.jacobian[0, 0] != good[0, 0]


def test_waypoint_servo_accepts_a_plain_uibvs_config():
    servo = WaypointServo(UIBVSConfig(max_step=0.02))
    assert isinstance(servo.config, WaypointConfig) and servo.config.max_step == 0.02
    plant = _linear(seed=13)
    assert servo.run(plant, plant.measure, np.full(3, 0.5)).converged


def test_failure_stalled_reexplores_then_gives_up():
    # After a few frames the error stops responding to motion (a blob that moves with the camera).
    plant = _linear(seed=12)
    stuck = np.array([5.0, -4.0, 0.2])

    def frozen_after(n):
        calls = {"n": 0}

        def measure():
            calls["n"] += 1
            return plant.measure() if calls["n"] <= n else stuck + 0.01 * (calls["n"] % 2)
        return measure

    # No re-exploration left: "stalled" after stall_steps frames without progress.
    cfg = UIBVSConfig(gain=0.5, stall_steps=10, max_reestimations=0, max_iterations=300)
    result = UIBVS(cfg).run(plant, frozen_after(12), np.full(3, 0.5))
    assert result.reason == ServoStatus.STALLED and not result.converged and result.iterations < 20
    # With a budget it re-explores first; here the fresh Jacobian is ~0 (nothing responds), so the
    # run ends on the singular Jacobian, still long before max_iterations.
    plant = _linear(seed=12)
    result = UIBVS(dataclasses.replace(cfg, max_reestimations=1)).run(plant, frozen_after(12), np.full(3, 0.5))
    assert result.reason == ServoStatus.SINGULAR_JACOBIAN and result.reestimations == 1 and result.iterations < 20
    plant = _linear(seed=12)
    off = UIBVS(dataclasses.replace(cfg, stall_steps=0, max_iterations=60)).run(plant, frozen_after(12),
                                                                             np.full(3, 0.5))
    assert off.reason == ServoStatus.MAX_ITERATIONS  # the check can be turned off
    with pytest.raises(ValueError, match="stall"):
        UIBVSConfig(stall_ratio=1.0)


def test_predicted_errors_carry_the_servo_through_an_occlusion():
    # The target is hidden from frame 30 on (exploration takes ~18): with `occluded` the servo follows e_k + J (q - q_k)
    # and converges on the prediction; without it, it holds still and reports the target lost.
    cfg = UIBVSConfig(gain=1.0, max_predicted_frames=200, max_lost_frames=5)

    def hidden_after(plant, n):
        calls = {"n": 0}

        def measure():
            calls["n"] += 1
            return plant.measure() if calls["n"] <= n else None
        return measure

    plant = _linear(seed=13)
    result = UIBVS(cfg).run(plant, hidden_after(plant, 30), np.full(3, 0.5), occluded=lambda: True)
    assert result.converged and result.predicted_frames > 0
    assert np.all(np.abs(plant.error()) < 2.0)  # the true error is small too (the plant is linear)
    assert any(r.predicted for r in result.history) and not any(r.lost for r in result.history)
    plant = _linear(seed=13)
    result = UIBVS(cfg).run(plant, hidden_after(plant, 30), np.full(3, 0.5))
    assert result.reason == ServoStatus.TARGET_LOST and result.predicted_frames == 0
    plant = _linear(seed=13)  # the budget ends the prediction: then lost frames count as usual
    short = UIBVS(dataclasses.replace(cfg, max_predicted_frames=2)).run(plant, hidden_after(plant, 30),
                                                                        np.full(3, 0.5), occluded=lambda: True)
    assert short.reason == ServoStatus.TARGET_LOST and short.predicted_frames == 2


@pytest.mark.parametrize("flagged", [True, False])
def test_a_restarted_measurement_takes_no_broyden_update(flagged):
    # A segmenter result replacing a tracked region shifts the error with no motion: a Broyden update
    # across it would take the shift for the motion's effect.
    plant = _linear(m=2, n=2, seed=5)
    calls = {"n": 0}
    jump_at = 12  # a few frames after the exploration's
    shift = np.array([25.0, -20.0])

    def measure():
        calls["n"] += 1
        return plant.measure() + (shift if calls["n"] >= jump_at else 0.0)

    servo = UIBVS(UIBVSConfig(gain=0.5, noise=None, max_iterations=jump_at))
    result = servo.run(plant, measure, np.full(2, 0.5), restarted=lambda: flagged and calls["n"] == jump_at)
    assert calls["n"] > jump_at and result.jacobian is not None
    drift = np.linalg.norm(result.jacobian - plant.jacobian) / np.linalg.norm(plant.jacobian)
    assert (drift < 0.05) if flagged else (drift > 0.05), drift
