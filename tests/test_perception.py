import numpy as np
import pytest

from langservo.perception import ModelPerception, OraclePerception, TrackingPerception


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
