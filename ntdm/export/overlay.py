"""Overlay of an inference result on its image: visible/occluded colouring, amodal contour, pose axes."""
from __future__ import annotations

import numpy as np
import torch

from ntdm.camera import Camera
from ntdm.io import to_numpy

VISIBLE_RGB = (40, 200, 60)  # green: object pixels explained by the model (FG)
OCCLUDED_RGB = (230, 40, 40)  # red: object pixels that look like background (occluded)
CONTOUR_RGB = (255, 230, 0)  # yellow: the amodal contour
AXES_RGB = ((255, 0, 0), (0, 200, 0), (40, 90, 255))  # object x, y, z


def overlay_image(image: np.ndarray, visible: np.ndarray, occluded: np.ndarray, amodal: np.ndarray,
                  camera: Camera | None = None, axis_length: float = 0.5, alpha: float = 0.45) -> np.ndarray:
    """RGB uint8 [H, W, 3] with the visible part tinted green, the occluded part red, the amodal
    contour in yellow and the object axes (x red, y green, z blue; ``axis_length`` object units)
    projected with ``camera`` from the object origin."""
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = (np.clip(img, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
    out = img.copy().astype(np.float32)
    for mask, rgb in ((visible, VISIBLE_RGB), (occluded, OCCLUDED_RGB)):
        m = np.asarray(mask, bool)
        out[m] = (1 - alpha) * out[m] + alpha * np.array(rgb, np.float32)
    out = out.astype(np.uint8)
    contours, _ = cv2.findContours(np.asarray(amodal, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.ascontiguousarray(out)
    cv2.drawContours(out, contours, -1, CONTOUR_RGB, 1)
    if camera is not None:
        like = camera.distance
        pts = torch.tensor([[0.0, 0.0, 0.0]] + [list(axis_length * e) for e in np.eye(3)], dtype=like.dtype,
                           device=like.device)
        with torch.no_grad():
            pix, depth = camera.project(pts)
        pix = to_numpy(pix)
        if bool((depth > 0).all()) and np.isfinite(pix).all():
            o = tuple(int(round(v)) for v in pix[0])
            for k in range(3):
                cv2.arrowedLine(out, o, tuple(int(round(v)) for v in pix[k + 1]), AXES_RGB[k], 1, tipLength=0.15)
    return out
