import numpy as np
import pytest

from langservo.perception import ModelPerception, OraclePerception, TrackingPerception
from langservo.perception.sides import SideFilterConfig, keep_side, named_side
from langservo.perception.upright import UprightConfig, quarter_turns, turn_image, unturn_maps


def _textured_scene(shift: tuple[int, int] = (0, 0), size: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """A textured square on a plain background, moved by `shift` (du, dv) pixels."""
    rng = np.random.default_rng(0)
    patch = rng.integers(0, 255, size=(24, 24, 3), dtype=np.uint8)
    image = np.full((size, size, 3), 90, np.uint8)
    mask = np.zeros((size, size), bool)
    u0, v0 = 30 + shift[0], 30 + shift[1]
    image[v0 : v0 + 24, u0 : u0 + 24] = patch
    mask[v0 : v0 + 24, u0 : u0 + 24] = True
    return image, mask


def test_oracle_returns_the_lookup_mask():
    image, mask = _textured_scene()
    perception = OraclePerception(lambda phrase: mask if phrase == "the box" else np.zeros_like(mask))
    maps = perception.saliency(image, ["the box", "the lemon"])
    assert maps.shape == (2, 96, 96) and maps.dtype == np.float32
    assert np.array_equal(maps[0] > 0.5, mask) and not maps[1].any()


def test_oracle_refuses_wrong_shape():
    image, _ = _textured_scene()
    with pytest.raises(ValueError, match="shape"):
        OraclePerception(lambda p: np.zeros((5, 5), bool)).saliency(image, ["the box"])


@pytest.mark.parametrize("prompts", [[], ["  "]])
def test_bad_prompts(prompts):
    image, mask = _textured_scene()
    with pytest.raises(ValueError, match="prompt"):
        OraclePerception(lambda p: mask).saliency(image, prompts)


def test_tracker_follows_a_moving_region():
    image0, mask0 = _textured_scene()
    first = {"calls": 0}

    def annotate(phrase):
        first["calls"] += 1
        return mask0

    tracker = TrackingPerception(annotate)
    assert np.array_equal(tracker.saliency(image0, ["the box"])[0] > 0.5, mask0)
    for step in range(1, 6):
        image, mask = _textured_scene((2 * step, step))
        tracked = tracker.saliency(image, ["the box"])[0] > 0.5
        iou = (tracked & mask).sum() / (tracked | mask).sum()
        assert iou > 0.8, (step, iou)
    assert first["calls"] == 1  # annotated once, never re-detected


def test_tracker_loses_an_occluded_region_for_good():
    image0, mask0 = _textured_scene()
    tracker = TrackingPerception(lambda p: mask0)
    tracker.saliency(image0, ["the box"])
    blank = np.full_like(image0, 90)
    assert not tracker.saliency(blank, ["the box"]).any()
    assert not tracker.saliency(image0, ["the box"]).any()  # no re-detection
    tracker.reset()
    assert tracker.saliency(image0, ["the box"]).any()


def test_tracker_cannot_start_on_textureless_region():
    image = np.full((64, 64, 3), 120, np.uint8)
    mask = np.zeros((64, 64), bool)
    mask[20:40, 20:40] = True
    assert not TrackingPerception(lambda p: mask).saliency(image, ["the glass"]).any()


class _FakePredictor:
    def predict(self, image, prompts):
        return np.full((len(prompts),) + image.shape[:2], 0.25, np.float32)


def test_model_perception_calls_the_predictor():
    image, _ = _textured_scene()
    maps = ModelPerception(_FakePredictor()).saliency(image, ["a", "b"])
    assert maps.shape == (2, 96, 96) and np.allclose(maps, 0.25)


def _two_blobs(size: int = 64) -> np.ndarray:
    """Two handle-like bars, the left one at u 10-15, the right one at u 40-45."""
    S = np.zeros((size, size), np.float32)
    S[20:44, 10:16] = 0.9
    S[20:44, 40:46] = 0.8
    S[18:20, 10:16] = 0.3  # a soft edge below threshold
    return S


@pytest.mark.parametrize(("phrase", "side"), [("the left closet handle", "left"),
                                              ("the handle of the Right closet door", "right"),
                                              ("the lemon", None), ("the left and the right handle", None),
                                              ("the leftover cake", None)])
def test_named_side(phrase, side):
    assert named_side(phrase) == side


def test_keep_side_keeps_the_named_region_and_its_soft_edge():
    S = _two_blobs()
    left = keep_side(S, "left")
    assert left[20:44, 10:16].min() == pytest.approx(0.9) and not left[:, 30:].any()
    assert left[18:20, 10:16].max() == pytest.approx(0.3)
    right = keep_side(S, "right")
    assert right[20:44, 40:46].min() == pytest.approx(0.8) and not right[:, :30].any()
    with pytest.raises(ValueError, match="side"):
        keep_side(S, "up")


def test_keep_side_leaves_one_region_or_a_speck_alone():
    S = np.zeros((64, 64), np.float32)
    S[20:44, 40:46] = 0.9
    assert keep_side(S, "left") is S  # one handle in view: nothing to choose
    S[5:7, 2:4] = 0.9  # a 4 px speck left of it is no candidate
    assert keep_side(S, "left") is S
    with pytest.raises(ValueError, match="min_share"):
        SideFilterConfig(min_share=0.0)


class _TwoBlobPredictor:
    def predict(self, image, prompts):
        return np.stack([_two_blobs() for _ in prompts])


def test_model_perception_resolves_the_named_side_unless_switched_off():
    image = np.zeros((64, 64, 3), np.uint8)
    maps = ModelPerception(_TwoBlobPredictor()).saliency(image, ["the left closet handle", "the closet"])
    assert maps[0][:, :30].any() and not maps[0][:, 30:].any()
    assert np.array_equal(maps[1], _two_blobs())  # no side named: the model's map
    raw = ModelPerception(_TwoBlobPredictor(), sides=None).saliency(image, ["the left closet handle"])
    assert np.array_equal(raw[0], _two_blobs())


# --- upright frames ---------------------------------------------------------------------------------

@pytest.mark.parametrize(("up", "k"), [((0.0, -1.0), 0), ((1.0, 0.0), 1), ((0.0, 1.0), 2), ((-1.0, 0.0), 3),
                                       ((0.8, -0.4), 1), ((0.1, -0.2), 0), (None, 0)])
def test_quarter_turns_bring_up_nearest_the_top(up, k):
    assert quarter_turns(up) == k


def test_quarter_turn_that_np_rot90_makes_moves_the_up_pixel_to_the_top():
    image = np.zeros((9, 9, 3), np.uint8)
    image[4, 8] = 255  # a mark on the right edge: up points right
    k = quarter_turns((1.0, 0.0))
    turned = turn_image(image, k)
    assert turned[0, 4].any() and turned.flags["C_CONTIGUOUS"]
    maps = turned[None, ..., 0].astype(np.float32)
    assert np.array_equal(unturn_maps(maps, k)[0], image[..., 0])


def test_quarter_turn_hysteresis_keeps_the_current_turn_near_a_diagonal():
    cfg = UprightConfig(hysteresis_deg=10.0)
    near_diag = (np.sin(np.radians(50)), -np.cos(np.radians(50)))  # 50 deg clockwise from the top
    assert quarter_turns(near_diag, cfg, current=0) == 0  # within 45 + 10 of upright: kept
    assert quarter_turns(near_diag, cfg, current=1) == 1
    far = (np.sin(np.radians(60)), -np.cos(np.radians(60)))
    assert quarter_turns(far, cfg, current=0) == 1
    with pytest.raises(ValueError, match="min_tilt"):
        UprightConfig(min_tilt=0.0)


class _UprightOnlyPredictor:
    """Marks the top row of whatever it is shown: a model that sees only in upright frames."""

    def __init__(self):
        self.shapes = []

    def predict(self, image, prompts):
        self.shapes.append(image.shape)
        S = np.zeros((len(prompts),) + image.shape[:2], np.float32)
        S[:, 0, :] = 1.0
        return S


def test_model_perception_segments_the_upright_frame_and_returns_maps_in_the_camera_frame():
    image = np.zeros((32, 48, 3), np.uint8)
    up_is_left = lambda: (-1.0, 0.0)  # noqa: E731 - the camera rolled: the world's up is the image's left
    pred = _UprightOnlyPredictor()
    maps = ModelPerception(pred, image_up=up_is_left).saliency(image, ["the drawer handle"])
    assert pred.shapes == [(48, 32, 3)]  # turned a quarter (a non-square frame shows it)
    assert maps.shape == (1, 32, 48) and maps[0][:, 0].all() and maps[0][:, 1:].sum() == 0  # the left column
    off = ModelPerception(_UprightOnlyPredictor(), image_up=up_is_left, upright=None).saliency(image, ["x"])
    assert off[0][0].all() and off[0][1:].sum() == 0  # switched off: the camera's own top row
    plain = ModelPerception(_UprightOnlyPredictor()).saliency(image, ["x"])  # no image_up: as given
    assert np.array_equal(plain, off)
