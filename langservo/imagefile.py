"""Reading image files for the project's readers: 8-bit RGB, 16-bit scaled, a pixel-count limit.

    pil = open_rgb("scene.png")        # PIL image, mode RGB, 8 bits a channel

Every reader of user image files goes through here (the segmenter, the LLM planner's image, the
dataset readers' header check), so a 16-bit PNG is scaled to 8 bits instead of clipped (PIL's
convert("RGB") turns every value over 255 white), and a huge image is refused before it is decoded
(a 10000 x 10000 PNG is 1.3 MB on disk and 5 GB decoded).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

MAX_PIXELS_ENV = "LANGSERVO_MAX_IMAGE_PIXELS"
DEFAULT_MAX_PIXELS = 40_000_000  # 8K video is 33 MP; a camera frame is under 1 MP


class ImageFileError(ValueError):
    """An image file that cannot be used (not an image, too large, an unsupported pixel format)."""


def max_pixels() -> int:
    """The pixel-count limit: LANGSERVO_MAX_IMAGE_PIXELS, else DEFAULT_MAX_PIXELS."""
    raw = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if not raw:
        return DEFAULT_MAX_PIXELS
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise ImageFileError(f"{MAX_PIXELS_ENV}={raw!r} must be a positive whole number of pixels")
    return value


def check_pixels(path: Path | str, width: int, height: int, limit: int | None = None) -> None:
    limit = max_pixels() if limit is None else limit
    if width * height > limit:
        raise ImageFileError(
            f"image {str(path)!r} is {width}x{height} = {width * height} pixels, over the limit of {limit}; "
            f"downscale it, or raise the limit with {MAX_PIXELS_ENV}=N")


def to_rgb8(im: Any) -> Any:
    """A PIL image as 8-bit RGB: 16-bit greyscale ("I;16*", "I") scaled by 1/257, not clipped."""
    from PIL import Image

    if im.mode in ("I;16", "I;16L", "I;16B", "I;16N", "I"):
        arr = np.asarray(im, dtype=np.float64)
        if im.mode == "I" and arr.min(initial=0) < 0:
            raise ImageFileError(f"image has negative pixel values (mode {im.mode}); give an 8- or 16-bit image")
        arr8 = np.clip(np.rint(arr / 257.0), 0, 255).astype(np.uint8)  # 65535 -> 255, 257 -> 1
        return Image.fromarray(arr8, "L").convert("RGB")
    if im.mode == "F":
        raise ImageFileError("floating-point images (mode F) have no fixed range; save as an 8- or 16-bit PNG")
    return im.convert("RGB")


def open_rgb(path: Path | str) -> Any:
    """The file at `path` as an 8-bit RGB PIL image, decoded. FileNotFoundError for a missing file,
    ImageFileError for one that is not an image, too large, or in an unusable pixel format."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"image file {str(p)!r} does not exist")
    limit = max_pixels()
    Image.MAX_IMAGE_PIXELS = None  # PIL's guard only warns up to twice its limit: ours, an error, replaces it
    try:
        with Image.open(p) as im:
            check_pixels(p, im.width, im.height, limit)  # from the header, before decoding
            im.load()
            if im.width == 0 or im.height == 0:
                raise ImageFileError(f"image {str(p)!r} has zero size ({im.width}x{im.height})")
            return to_rgb8(im)
    except UnidentifiedImageError:
        raise ImageFileError(f"cannot read image {str(p)!r}: not an image file PIL can read; "
                             "give a PNG or JPEG") from None
    except OSError as exc:  # truncated or corrupt data
        raise ImageFileError(f"cannot read image {str(p)!r}: {exc}; give a PNG or JPEG") from None


def check_image_header(path: Path | str) -> None:
    """The pixel-count limit from the file's header only (for readers that decode with OpenCV)."""
    from PIL import Image, UnidentifiedImageError

    limit = max_pixels()
    Image.MAX_IMAGE_PIXELS = None  # see open_rgb
    try:
        with Image.open(path) as im:
            size = im.size
    except (UnidentifiedImageError, OSError):
        return  # not for PIL to judge: the decoder reports what is wrong
    check_pixels(path, *size, limit)
