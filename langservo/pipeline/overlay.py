"""Video frames of a servo run: the eye-in-hand image with masks, features and errors drawn."""

from __future__ import annotations

import cv2
import numpy as np

from langservo.geometry import draw_constraints
from langservo.pipeline.runner import StepEvent
from langservo.pixels import REFERENCE_WIDTH

MIN_VIDEO_SIDE = REFERENCE_WIDTH  # smaller cameras are upscaled to it so the overlay text stays readable


def overlay_frame(event: StepEvent, threshold: float = 0.5) -> np.ndarray:
    """(H', W', 3) uint8 frame of one control iteration (`geometry.draw_constraints` + stage label).

    Images smaller than `MIN_VIDEO_SIDE` are upscaled (nearest) before drawing.
    """
    image = event.image
    h, w = image.shape[:2]
    scale = max(1, int(np.ceil(MIN_VIDEO_SIDE / min(h, w))))
    masks = {k: v >= threshold for k, v in event.maps.items()}
    features = event.features
    if scale > 1:
        from langservo.geometry import SaliencyFeatures

        image = cv2.resize(image, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        masks = {k: cv2.resize(m.astype(np.uint8), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST) > 0
                 for k, m in masks.items()}
        features = {k: _scaled(f, scale, SaliencyFeatures) for k, f in features.items()}
    frame = draw_constraints(image, features, event.constraints, masks=masks, error=event.error)
    label = f"{event.stage} it {event.record.iteration}" + (" LOST" if event.record.lost else "")
    H = frame.shape[0]
    cv2.rectangle(frame, (0, H - 18), (8 * len(label) + 8, H), (0, 0, 0), -1)
    cv2.putText(frame, label, (4, H - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return frame


def _scaled(f, s: int, cls):  # noqa: ANN001, ANN202 - SaliencyFeatures in, SaliencyFeatures out
    """Features in the pixel frame of an image upscaled by `s` (pixel centres map to centres)."""
    if f.lost:
        return f
    a, b, c = f.line
    pt = (np.asarray(f.point) + 0.5) * s - 0.5
    ends = (np.asarray(f.endpoints) + 0.5) * s - 0.5
    c_new = -(a * pt[0] + b * pt[1])
    return cls(point=pt, line=np.array([a, b, c_new]), angle=f.angle, endpoints=ends, elongation=f.elongation,
               area=f.area * s * s, confidence=f.confidence, lost=f.lost, reason=f.reason,
               eigenvalues=np.asarray(f.eigenvalues) * s * s)


class SideBySide:
    """Video frames of `overlay_frame` with a third-person view of the arm to their right.

    The overview (`langservo.sim.overview`, a TinyRenderer frame of the whole arm) is rendered at the
    overlay's height, once per control iteration.
    """

    def __init__(self, world, threshold: float = 0.5) -> None:  # noqa: ANN001 - a SimWorld
        self.world = world
        self.threshold = threshold
        self._camera = None

    def frame(self, event: StepEvent) -> np.ndarray:
        """(H, W + H, 3) uint8: the eye-in-hand overlay, then the overview."""
        left = overlay_frame(event, self.threshold)
        h = left.shape[0]
        if self._camera is None:  # one camera (and one ghost arm) per world, sized by the first frame
            from langservo.sim.overview import OverviewCamera, OverviewConfig

            self._camera = OverviewCamera(self.world, OverviewConfig(width=h, height=h))
        right = self._camera.render()
        if right.shape[0] != h:
            right = cv2.resize(right, (h, h), interpolation=cv2.INTER_AREA)
        return np.concatenate([left, right], axis=1)
