"""The paper's reference camera width and the rule for scaling pixel quantities to another camera.

Pixel tolerances, radii and search distances in this project are stated at the paper's 336 px camera
(`REFERENCE_WIDTH`) and scale linearly with the image width, so one configuration serves every size.
"""

REFERENCE_WIDTH = 336  # px: the camera and model input side of the paper's experiments


def at_width(px: float, width: int, reference_width: int = REFERENCE_WIDTH) -> float:
    """`px`, stated at `reference_width`, scaled to an image `width` px wide."""
    if width <= 0 or reference_width <= 0:
        raise ValueError(f"image widths must be positive, got width={width}, reference_width={reference_width}")
    return px * width / reference_width
