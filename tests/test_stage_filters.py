"""Each stage rule alone on real arrays (its effect), and that switching it off leaves it out of the stages."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from langservo.geometry import (
    ConstraintSpec,
    ObjectGripperInteraction,
    ObjectObjectInteraction,
    constraint_errors,
    gripper_features,
    saliency_features,
)
from langservo.pipeline.filters import (
    ArmMask,
    CarriedFallback,
    CarriedGate,
    CarriedMask,
    ClearOccluders,
    FillOccluded,
    Frame,
    HiddenBehindCarried,
    LostNearGoal,
    ParAngleConfig,
    ParAsAngle,
    ImpliedP2L,
    RoundTargetPar,
    SliverConfig,
    SliverRule,
    StageState,
    TargetGate,
    TouchingOccluder,
    TrackOutline,
)
from langservo.pipeline.run_config import TaskRunConfig
from langservo.pipeline.stages import StageSpec, build_stage, stage_rules

H = W = 96
VV, UU = np.mgrid[0:H, 0:W]
GRASP = (ConstraintSpec("p2p"), ConstraintSpec("par"))
PLACE = (ConstraintSpec("p2p", "carried", "target"),)
DEFAULT_CONFIG = TaskRunConfig()  # frozen: one instance is a safe default for rules()


def disc(u: float, v: float, r: float) -> np.ndarray:
    return (UU - u) ** 2 + (VV - v) ** 2 <= r * r


def bar(u: float, v: float, half_long: float, half_short: float, vertical: bool = False) -> np.ndarray:
    du, dv = (half_short, half_long) if vertical else (half_long, half_short)
    return (np.abs(UU - u) <= du) & (np.abs(VV - v) <= dv)


def frame(target: np.ndarray, carried: np.ndarray | None = None) -> Frame:
    maps = {"target": target.astype(np.float32)}
    if carried is not None:
        maps["carried"] = carried.astype(np.float32)
    return Frame(np.zeros((H, W, 3), np.uint8), maps)


def grasp_error(target: np.ndarray):
    """The grasp stage's (p2p, par) error of a target region against the gripper's features."""
    feats = {"gripper": gripper_features(W, H), "target": saliency_features(target.astype(np.float32))}
    return constraint_errors(list(GRASP), feats)


class SelfMaskingEnv:
    """Only what `ArmMask` asks of an environment: the arm's pixels."""

    def __init__(self) -> None:
        self.calls = 0

    def self_mask(self) -> np.ndarray:
        self.calls += 1
        return bar(W / 2, H - 5, 10, 5)

    def grasp(self, pixel=None):
        raise AssertionError("not called in these tests")

    place = pour = pull = grasp


def kinds(rules_list) -> list[type]:
    return [type(r) for r in rules_list]


def rules(carries: bool, config: TaskRunConfig = DEFAULT_CONFIG, env=None):
    spec = StageSpec("place" if carries else "grasp", {"target": "the bowl", "carried": "the lemon"},
                     PLACE if carries else GRASP, carries, "place" if carries else "grasp",
                     "carried" if carries else "gripper")
    make = ObjectObjectInteraction if carries else ObjectGripperInteraction
    inter = make(list(spec.constraints), (W, H))
    return stage_rules(spec, env if env is not None else SelfMaskingEnv(), inter, config, W)


# --- which stage gets which rule, and switching one off -------------------------------------------
def test_the_default_stages_rules_in_order():
    grasp, place = rules(False), rules(True)
    assert kinds(grasp.map_filters) == [ArmMask, ClearOccluders, TargetGate, FillOccluded]
    assert kinds(place.map_filters) == [ArmMask, CarriedGate, CarriedMask, CarriedFallback, ClearOccluders,
                                        TargetGate, FillOccluded, TrackOutline]
    assert kinds(grasp.error_filters) == [SliverRule, ImpliedP2L, RoundTargetPar, ParAsAngle]
    assert kinds(place.error_filters) == [ImpliedP2L, RoundTargetPar, ParAsAngle, HiddenBehindCarried]
    assert kinds(grasp.occlusion_rules) == kinds(place.occlusion_rules) == [TouchingOccluder, LostNearGoal]


@pytest.mark.parametrize("field, off, rule", [
    ("arm_mask", False, ArmMask),
    ("carried_occluder", False, CarriedMask),
    ("carried_fallback", False, CarriedFallback),
    ("clear_occluders", False, ClearOccluders),
    ("fill", None, FillOccluded),
    ("track_outline", None, TrackOutline),
    ("sliver", None, SliverRule),
    ("implied_p2l", False, ImpliedP2L),
    ("round_target", None, RoundTargetPar),
    ("par_as_angle", None, ParAsAngle),
    ("hidden_behind_carried", None, HiddenBehindCarried),
    ("touching_occluder", None, TouchingOccluder),
    ("lost_near_goal_px", None, LostNearGoal),
])
def test_switching_a_rule_off_leaves_only_it_out(field, off, rule):
    config = dataclasses.replace(TaskRunConfig(), **{field: off})
    for carries in (False, True):
        on = rules(carries)
        without = rules(carries, config)
        for name in ("map_filters", "error_filters", "occlusion_rules"):
            expected = [k for k in kinds(getattr(on, name)) if k is not rule]
            assert kinds(getattr(without, name)) == expected


def test_no_gate_leaves_out_both_gates_and_the_clearing_before_them():
    place = rules(True, TaskRunConfig(gate=None))
    assert kinds(place.map_filters) == [ArmMask, CarriedMask, CarriedFallback, FillOccluded, TrackOutline]


def test_an_environment_without_self_mask_gets_no_arm_mask():
    assert ArmMask not in kinds(rules(False, env=object()).map_filters)


def test_build_stage_uses_the_rules_and_the_primitive():
    env = SelfMaskingEnv()
    spec = StageSpec("grasp", {"target": "the lemon"}, GRASP, False, "grasp", "gripper")
    stage = build_stage(spec, env, perception=None, size=(W, H), config=TaskRunConfig(sliver=None))
    assert SliverRule not in kinds(stage.rules.error_filters)
    assert stage.primitive == env.grasp and stage.state.threshold == stage.interaction.feature_config.threshold


def test_a_perception_that_judges_partial_results_gets_no_sliver_rule():
    from langservo.perception.background import BackgroundPerception
    from langservo.perception.latency import SimulatedLatency

    spec = StageSpec("grasp", {"target": "the lemon"}, GRASP, False, "grasp", "gripper")
    background = BackgroundPerception(TrackedPerception(), SimulatedLatency(1.0, lambda: 0.0, lambda s: None))
    with_rule = build_stage(spec, SelfMaskingEnv(), perception=None, size=(W, H), config=DEFAULT_CONFIG)
    without = build_stage(spec, SelfMaskingEnv(), perception=background, size=(W, H), config=DEFAULT_CONFIG)
    assert SliverRule in kinds(with_rule.rules.error_filters)
    assert SliverRule not in kinds(without.rules.error_filters)


class TrackedPerception:
    """A background front-end's segmenter stand-in: a disc."""

    name = "fake"

    def reset(self) -> None:
        return None

    def saliency(self, image, prompts):
        return disc(30.0, 30.0, 8).astype(np.float32)[None]


class CameraEnv(SelfMaskingEnv):
    def camera_image(self) -> np.ndarray:
        return np.zeros((H, W, 3), np.uint8)


def test_a_tracking_perception_is_told_what_moves_with_the_camera():
    class Hinted(TrackedPerception):
        def __init__(self) -> None:
            self.static: list[np.ndarray] = []

        def set_static(self, mask) -> None:
            self.static.append(mask)

    spec = StageSpec("grasp", {"target": "the lemon"}, GRASP, False, "grasp", "gripper")
    perception = Hinted()
    stage = build_stage(spec, CameraEnv(), perception, size=(W, H), config=DEFAULT_CONFIG)
    stage.measure()  # the arm mask is looked up by this frame's rules
    assert perception.static == []
    stage.measure()
    assert len(perception.static) == 1 and np.array_equal(perception.static[0], bar(W / 2, H - 5, 10, 5))


# --- map filters ----------------------------------------------------------------------------------
def test_arm_mask_is_looked_up_once():
    env, state = SelfMaskingEnv(), StageState(0.5)
    rule = ArmMask(env)
    rule.apply(frame(disc(40, 40, 6)), state)
    rule.apply(frame(disc(40, 40, 6)), state)
    assert env.calls == 1 and state.self_mask.dtype == bool and state.self_mask.sum() == bar(W / 2, H - 5, 10, 5).sum()


def test_carried_gate_keeps_the_most_salient_object():
    held = disc(48, 76, 10)
    f = frame(disc(48, 40, 6), carried=held | disc(10, 10, 3))
    CarriedGate().apply(f, StageState(0.5))
    assert np.array_equal(f.maps["carried"] >= 0.5, held)


def test_carried_mask_is_the_carried_region():
    state = StageState(0.5)
    CarriedMask().apply(frame(disc(48, 40, 6), carried=disc(48, 76, 10)), state)
    assert np.array_equal(state.carried_mask, disc(48, 76, 10))
    later = StageState(0.5)
    CarriedMask().apply(frame(disc(48, 40, 6)), later)  # the carried object's map is no longer asked for
    assert later.carried_mask is None


def test_carried_fallback_puts_the_gripper_point_in_for_an_unseen_carried_object():
    inter = ObjectObjectInteraction(list(PLACE), (W, H))
    state = StageState(0.5, carried_mask=np.zeros((H, W), bool))
    CarriedFallback(inter).apply(frame(disc(48, 40, 6), carried=np.zeros((H, W))), state)
    assert state.carried_fallback_used and state.carried_mask is None
    assert np.allclose(inter.carried.point, gripper_features(W, H).point)
    seen = ObjectObjectInteraction(list(PLACE), (W, H))
    CarriedFallback(seen).apply(frame(disc(48, 40, 6), carried=disc(48, 76, 10)), StageState(0.5))
    assert seen.carried is None


def test_clear_occluders_clears_the_arm_and_the_carried_object():
    arm, held = bar(48, 90, 10, 5), disc(48, 70, 8)
    f = frame(np.ones((H, W)))
    ClearOccluders().apply(f, StageState(0.5, self_mask=arm, carried_mask=held))
    assert not f.maps["target"][arm | held].any() and f.maps["target"][~(arm | held)].all()


def test_target_gate_drops_a_blob_far_from_last_frames_region():
    target, stray = disc(30, 30, 6), disc(80, 80, 8)
    state = StageState(0.5, gated=disc(31, 30, 6))
    f = frame(target | stray)
    TargetGate().apply(f, state)
    assert np.array_equal(f.maps["target"] >= 0.5, target) and np.array_equal(state.gated, target)
    empty = frame(stray)
    TargetGate().apply(empty, state)  # nothing near the last region: lost, the last region is kept
    assert not empty.maps["target"].any() and np.array_equal(state.gated, target)


def test_fill_occluded_fills_the_hidden_middle_of_a_ring():
    bowl, held = disc(48, 48, 20), disc(48, 48, 10)
    f = frame(bowl & ~held)
    FillOccluded().apply(f, StageState(0.5, carried_mask=held))
    assert (f.maps["target"] >= 0.5)[held].all()
    untouched = frame(bowl & ~held)
    FillOccluded().apply(untouched, StageState(0.5))  # nothing in front: the map stays
    assert not (untouched.maps["target"] >= 0.5)[held].any()


def test_track_outline_keeps_a_box_whole_behind_the_carried_object():
    held = disc(48, 62, 16)
    state = StageState(0.5, carried_mask=held)
    rule = TrackOutline()
    whole = bar(48, 30, 30, 6)
    first = frame(whole)
    rule.apply(first, state)  # clear of the carried object: this is the outline, the map stays
    assert np.array_equal(first.maps["target"] >= 0.5, whole)
    for step in range(1, 7):  # the camera moves: the box slides under the carried object, 4 px a frame
        moved = bar(48 + step / 2, 30 + 4 * step, 30, 6)
        later = frame(moved & ~held)
        rule.apply(later, state)
    region = later.maps["target"] >= 0.5
    assert (region ^ moved).sum() <= 0.05 * moved.sum()
    assert np.array_equal(state.gated, region)
    untracked = frame(moved & ~held)
    TrackOutline().apply(untracked, StageState(0.5, carried_mask=held))  # never seen whole: its outline is
    assert np.array_equal(untracked.maps["target"] >= 0.5, moved & ~held)  # what it shows, the map stays


# --- error filters --------------------------------------------------------------------------------
def test_sliver_rule_drops_a_region_that_halved():
    rule, state = SliverRule(SliverConfig(min_area_ratio=0.5, window=3)), StageState(0.5)
    handle = bar(48, 60, 12, 4)
    for region in (handle, handle):
        f = frame(region)
        f.region = region
        assert rule.apply(grasp_error(region), f, state) is not None
    sliver = bar(44, 60, 4, 4)
    f = frame(sliver)
    f.region = sliver
    assert rule.apply(grasp_error(sliver), f, state) is None
    assert rule.apply(None, f, state) is None
    with pytest.raises(ValueError, match="min_area_ratio"):
        SliverConfig(min_area_ratio=1.0)


def test_round_target_par_zeroes_the_par_rows_of_a_round_target():
    rule = RoundTargetPar(min_elongation=1.5)
    for region, zeroed in ((disc(30, 40, 8), True), (bar(30, 40, 12, 3), False)):
        err = grasp_error(region)
        f = frame(region)
        f.target = saliency_features(region.astype(np.float32))
        out = rule.apply(err, f, StageState(0.5))
        assert np.array_equal(out.part(GRASP[0]), err.part(GRASP[0]))
        assert (out.part(GRASP[1]) == 0).all() == zeroed


def test_p2l_beside_p2p_from_the_same_point_counts_as_satisfied():
    # The pepper bottle seen from straight above (held-out seeds 6-9): a round region's axis is noise,
    # and its p2l row held the p2p motion back. Beside p2p it adds nothing; alone it is the whole servo.
    p2l, p2p = ConstraintSpec("p2l"), ConstraintSpec("p2p")
    for region in (disc(30, 70, 8), bar(30, 70, 12, 3)):
        feats = {"gripper": gripper_features(W, H), "target": saliency_features(region.astype(np.float32))}
        f = frame(region)
        f.target = feats["target"]
        both = constraint_errors([p2l, p2p], feats)
        assert abs(float(both.part(p2l)[0])) > 1.0  # the region's centre is off the gripper's point
        out = ImpliedP2L().apply(both, f, StageState(0.5))
        assert np.array_equal(out.part(p2p), both.part(p2p)) and float(out.part(p2l)[0]) == 0.0
        alone = constraint_errors([p2l], feats)
        assert np.array_equal(ImpliedP2L().apply(alone, f, StageState(0.5)).vector, alone.vector)


def test_par_as_angle_servoes_the_angle_continued_across_90_degrees():
    rule, state = ParAsAngle(ParAngleConfig()), StageState(0.5)
    near_across = grasp_error(bar(30, 40, 14, 2))  # a horizontal bar: 90 deg from the gripper's line
    sine = float(near_across.part(GRASP[1])[0])
    out = rule.apply(near_across, frame(bar(30, 40, 14, 2)), state)
    theta = float(out.part(GRASP[1])[0])
    assert theta == pytest.approx(np.arcsin(np.clip(sine, -1, 1))) and abs(theta) > np.pi / 3
    flipped = dataclasses.replace(near_across, vector=near_across.vector * np.array([1, 1, -1]))
    crossed = float(rule.apply(flipped, frame(bar(30, 40, 14, 2)), state).part(GRASP[1])[0])
    assert np.sign(crossed) == np.sign(theta) and abs(crossed) == pytest.approx(np.pi - abs(theta))
    assert np.array_equal(out.part(GRASP[0]), near_across.part(GRASP[0]))  # point rows stay pixels


def test_hidden_behind_carried_takes_a_vanished_target_as_aligned():
    held = disc(48, 76, 10)
    last = disc(48, 69, 4)  # touching the carried object, 7 px from its centre (radius 10 px)
    inter = ObjectObjectInteraction(list(PLACE), (W, H))
    inter.set_carried(saliency_features(held.astype(np.float32)))
    err = inter.errors(last.astype(np.float32))
    state = StageState(0.5, carried_mask=held, last_target_mask=last, last_error=err)
    rule = HiddenBehindCarried()
    f = frame(np.zeros((H, W)))
    assert rule.apply(None, f, state) is None and f.hidden
    far = StageState(0.5, carried_mask=held, last_target_mask=disc(48, 30, 4), last_error=err)
    f = frame(np.zeros((H, W)))
    rule.apply(None, f, far)
    assert not f.hidden  # last seen away from the carried object: lost, not hidden
    beside = disc(48, 64, 4)  # touching, but 12 px from alignment: more than the carried object's radius
    wide = StageState(0.5, carried_mask=held, last_target_mask=beside,
                      last_error=inter.errors(beside.astype(np.float32)))
    f = frame(np.zeros((H, W)))
    rule.apply(None, f, wide)
    assert not f.hidden
    f = frame(last)
    assert rule.apply(err, f, state) is err and not f.hidden


# --- occlusion rules ------------------------------------------------------------------------------
def test_touching_occluder_counts_a_target_last_seen_against_the_arm_as_hidden():
    arm = bar(48, 90, 10, 5)
    rule = TouchingOccluder(contact_px=3)
    assert rule.hidden(StageState(0.5, self_mask=arm, gated=bar(48, 82, 4, 2)))
    assert not rule.hidden(StageState(0.5, self_mask=arm, gated=disc(20, 20, 4)))
    assert not rule.hidden(StageState(0.5, gated=bar(48, 82, 4, 2)))  # nothing in front of it


def test_lost_near_goal_counts_a_target_lost_close_to_its_goal_as_hidden():
    gripper = gripper_features(W, H).point
    near = grasp_error(bar(gripper[0] + 3, gripper[1] - 2, 2, 10, vertical=True))
    far = grasp_error(bar(gripper[0] + 30, gripper[1] - 2, 2, 10, vertical=True))
    rule = LostNearGoal(radius_px=8.0)
    assert rule.hidden(StageState(0.5, last_measured=near))
    assert not rule.hidden(StageState(0.5, last_measured=far))
    assert not rule.hidden(StageState(0.5))
