import imageio.v3 as iio
import numpy as np
import pytest

from langservo.pipeline.videofile import VideoRecorder


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_is_written(tmp_path, suffix):
    rec = VideoRecorder(tmp_path / f"run{suffix}", every=2)
    for i in range(6):
        rec.add(np.full((31, 40, 3), i * 40, np.uint8))
    path = rec.write()
    assert path.exists() and path.stat().st_size > 0
    frames = iio.imread(path)
    assert len(frames) == 3


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="mp4 or .gif"):
        VideoRecorder(tmp_path / "x.avi")
    rec = VideoRecorder(tmp_path / "x.gif")
    with pytest.raises(ValueError, match="uint8"):
        rec.add(np.zeros((4, 4), np.float32))
    assert rec.write() is None
