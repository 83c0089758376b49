"""An overlay of one measured frame: boxes coloured by status, measuring bands and width segments."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.stalks.measure import FrameStalks

#: Box colours (RGB) by status: measured green, placed without a width orange, unplaced red.
MEASURED_RGB, UNMEASURED_RGB, UNPLACED_RGB = (40, 220, 60), (255, 160, 0), (230, 30, 30)
SEGMENT_RGB = (255, 0, 255)
BAND_RGB = (0, 200, 255)


def frame_overlay(image: NDArray[np.uint8], result: FrameStalks) -> NDArray[np.uint8]:
    """``(H, W, 3)`` uint8 copy of the left image with each detection's box, measuring band and
    width segment (labelled with the width in mm)."""
    canvas = np.ascontiguousarray(image.copy())
    scale = max(1, round(canvas.shape[1] / 640))  # lines stay visible on large images
    for view in result.views:
        u0, v0, u1, v1 = (int(round(c)) for c in view.box)
        colour = (MEASURED_RGB if view.status == "measured" else
                  UNPLACED_RGB if view.status in ("no depth", "12 in not in view") else UNMEASURED_RGB)
        cv2.rectangle(canvas, (u0, v0), (u1 - 1, v1 - 1), colour, scale)
        if view.band[0] >= 0:
            cv2.rectangle(canvas, (u0, view.band[0]), (u1 - 1, view.band[1] - 1), BAND_RGB, 1)
        if view.status == "measured":
            (a, b), (c, d) = np.rint(view.segment).astype(int)
            cv2.line(canvas, (int(a), int(b)), (int(c), int(d)), SEGMENT_RGB, scale)
            cv2.putText(canvas, f"{1000 * view.width_m:.1f}", (u0, max(12, view.band[0] - 4)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.4 * scale, (255, 255, 255), scale)
    return canvas


__all__ = ["frame_overlay"]
