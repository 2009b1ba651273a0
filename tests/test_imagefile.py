"""Image files for every reader in the project (issue 21 items 7, 9, 10)."""

from __future__ import annotations

import struct
import time
import zlib

import numpy as np
import pytest
from PIL import Image

from langservo.imagefile import ImageFileError, open_rgb


def _png16(path, values):
    Image.fromarray(np.asarray(values, dtype=np.uint16)).save(path)  # mode I;16, 16 bits on disk
    return path


def _readers():
    from langservo.data.imageio import read_rgb
    from langservo.planning.llm import encode_image
    from langservo.segmentation.predictor import load_rgb

    def via_llm(path):
        import base64
        import io

        url = encode_image(path)
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB"))

    return {"segmentation.load_rgb": load_rgb, "data.read_rgb": read_rgb, "planning.encode_image": via_llm,
            "imagefile.open_rgb": lambda p: np.asarray(open_rgb(p))}


@pytest.mark.parametrize("reader", list(_readers()))
def test_16_bit_png_is_scaled_to_8_bits_by_every_reader(tmp_path, reader):
    """A 16-bit PNG was clipped: every value over 255 became white (99.6% of the range)."""
    values = np.array([[0, 257, 32768], [65535, 1000, 51400]])
    path = _png16(tmp_path / "deep.png", values)
    rgb = np.asarray(_readers()[reader](path))
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    expected = np.rint(values / 257.0)
    assert np.abs(rgb[..., 0].astype(int) - expected).max() <= 1, rgb[..., 0]
    assert (rgb[..., 0] == rgb[..., 2]).all()


def _png_claiming(path, width, height):
    """A valid small PNG whose header claims width x height (decoding it would need width*height bytes)."""
    Image.new("L", (4, 4)).save(path)
    data = bytearray(path.read_bytes())
    ihdr = data[12:29]  # type + 13 bytes of IHDR data
    ihdr[4:12] = struct.pack(">II", width, height)
    data[12:29] = ihdr
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(ihdr)))
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("reader", list(_readers()))
def test_an_image_over_the_pixel_limit_is_refused_before_decoding(tmp_path, reader):
    """A 10000 x 10000 PNG (1.3 MB on disk) took 66 s and 5 GB."""
    path = _png_claiming(tmp_path / "bomb.png", 10000, 10000)
    t0 = time.perf_counter()
    with pytest.raises(ImageFileError, match=r"10000x10000 = 100000000 pixels, over the limit of 40000000.*"
                                             "LANGSERVO_MAX_IMAGE_PIXELS"):
        _readers()[reader](path)
    assert time.perf_counter() - t0 < 1.0


def test_the_pixel_limit_is_configurable(tmp_path, monkeypatch):
    path = tmp_path / "small.png"
    Image.new("RGB", (100, 100)).save(path)
    monkeypatch.setenv("LANGSERVO_MAX_IMAGE_PIXELS", "5000")
    with pytest.raises(ImageFileError, match="over the limit of 5000"):
        open_rgb(path)
    monkeypatch.setenv("LANGSERVO_MAX_IMAGE_PIXELS", "lots")
    with pytest.raises(ImageFileError, match="must be a positive whole number"):
        open_rgb(path)
    monkeypatch.setenv("LANGSERVO_MAX_IMAGE_PIXELS", str(200_000_000))
    assert open_rgb(path).size == (100, 100)


def test_plan_image_that_is_not_an_image_is_a_clear_error(tmp_path, capsys):
    """`plan --image notes.txt` gave a traceback."""
    from langservo.cli import main

    notes = tmp_path / "notes.txt"
    notes.write_text("buy lemons\n")
    for planner in (["--planner", "rules"], ["--planner", "llm", "--base-url", "http://127.0.0.1:9/v1"]):
        assert main(["plan", "grasp the apple", "--image", str(notes), *planner]) == 1
        err = capsys.readouterr().err
        assert "cannot read image" in err and "not an image file PIL can read" in err and "Traceback" not in err
