"""Marker detection: sub-pixel centres of bright, round blobs in grey images.

Method: a global threshold, the external contours of the thresholded image
(OpenCV), then per blob the intensity-weighted centre of mass over the blob's
bounding box plus a margin, with the local background (mean of the box's pixels
outside the blob) and its noise removed from the weights. Blobs are rejected by size,
circularity of the outline, elongation of the intensity distribution and
contrast against the local background.

Pixel convention (OpenCV's, as in `capture.camera`): the centre of pixel
(row i, column j) is at (x, y) = (j, i).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DetectConfig:
    """Detection settings (data/reconstruct.toml, [detect]); see that file for their meaning."""

    threshold: int
    min_area_px: float
    max_area_px: float
    min_circularity: float
    circularity_min_area_px: float
    max_elongation: float
    min_contrast: float
    roi_margin_px: int
    noise_sigmas: float
    search_margin_px: float
    full_frame_every: int

    @classmethod
    def from_dict(cls, d: dict) -> "DetectConfig":
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})


@dataclass
class Detections:
    """The markers found in one image.

    centres: (n, 2) sub-pixel (x, y) in distorted pixels; areas: (n,) pixels above the
    threshold; peaks: (n,) peak grey level; contrast: (n,) peak minus local background.
    """

    centres: np.ndarray
    areas: np.ndarray
    peaks: np.ndarray
    contrast: np.ndarray

    def __len__(self) -> int:
        return len(self.centres)

    @classmethod
    def empty(cls) -> "Detections":
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0))


def to_grey(image: np.ndarray) -> np.ndarray:
    """An (H, W) uint8 grey image from (H, W), (H, W, 1) or RGB (H, W, 3) uint8."""
    if image.ndim == 3:
        if image.shape[2] == 1:
            return image[..., 0]
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image


def blob_centre(roi: np.ndarray, mask: np.ndarray, noise_sigmas: float,
                region: np.ndarray | None = None) -> tuple[float, float, float, float, float] | None:
    """Intensity-weighted centre of the blob in `roi` (uint8 grey), in roi pixel coordinates.

    mask: the roi's thresholded pixels of this blob (255); region: the pixels that may
    carry weight (default all of the roi). The background is the mean of the region's
    pixels outside the mask and its noise their standard deviation; weights are the grey
    levels above background + `noise_sigmas` noise (a level uniform over the region, so
    a symmetric blob's centre is not biased by it). Returns (x, y, peak, contrast,
    elongation) or None if no pixel carries weight.
    """
    outside = cv2.bitwise_not(mask) if region is None else cv2.bitwise_and(region, cv2.bitwise_not(mask))
    mean, std = cv2.meanStdDev(roi, mask=outside)
    background = float(mean[0, 0])
    weights = cv2.subtract(roi.astype(np.float32), background + noise_sigmas * float(std[0, 0]))
    np.maximum(weights, 0, out=weights)
    if region is not None:
        weights[region == 0] = 0
    m = cv2.moments(weights)
    if m["m00"] <= 0:
        return None
    # principal axes of the intensity distribution, from the central second moments
    mu20, mu02, mu11 = m["mu20"], m["mu02"], m["mu11"]
    spread = np.sqrt(4 * mu11 * mu11 + (mu20 - mu02) ** 2)
    major, minor = mu20 + mu02 + spread, mu20 + mu02 - spread
    elongation = float(np.sqrt(major / minor)) if minor > 0 else np.inf
    peak = cv2.minMaxLoc(roi, mask)[1]
    return m["m10"] / m["m00"], m["m01"] / m["m00"], peak, peak - background, elongation


def detect_markers(image: np.ndarray, config: DetectConfig,
                   region: tuple[int, int, int, int] | None = None) -> Detections:
    """Sub-pixel centres of the marker-like bright blobs of one image.

    image: (H, W) uint8 grey (or RGB, converted). region: (x0, y0, x1, y1) pixels to
    search (default the whole image); centres are in the whole image's pixels either way.
    Returns the accepted blobs.
    """
    grey = to_grey(image)
    if region is not None:
        x0, y0, x1, y1 = region
        found = detect_markers(grey[y0:y1, x0:x1], config)
        found.centres += (x0, y0)
        return found
    _, binary = cv2.threshold(grey, config.threshold, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return Detections.empty()
    height, width = grey.shape
    margin = config.roi_margin_px
    boxes = np.array([cv2.boundingRect(c) for c in contours]).reshape(-1, 4)
    big = boxes[:, 2] * boxes[:, 3] >= config.min_area_px
    rows = []
    for k in np.flatnonzero(big):
        contour = contours[k]
        x, y, w, h = boxes[k]
        x0, y0 = max(x - margin, 0), max(y - margin, 0)
        x1, y1 = min(x + w + margin, width), min(y + h + margin, height)
        mask = binary[y0:y1, x0:x1]
        near = big & (boxes[:, 0] < x1) & (boxes[:, 0] + boxes[:, 2] > x0) & \
            (boxes[:, 1] < y1) & (boxes[:, 1] + boxes[:, 3] > y0)
        if near.sum() > 1:
            # another blob reaches into this one's box: keep to this blob's own pixels and
            # the margin around them, or the neighbour's rim pulls the centre
            own = np.zeros(mask.shape, np.uint8)
            cv2.drawContours(own, [contour], -1, 255, -1, offset=(-x0, -y0))
            mask = cv2.bitwise_and(mask, own)
            region = cv2.dilate(own, np.ones((2 * margin + 1, 2 * margin + 1), np.uint8))
        else:
            region = None
        area = cv2.countNonZero(mask)
        if not config.min_area_px <= area <= config.max_area_px:
            continue
        if area >= config.circularity_min_area_px:
            perimeter = cv2.arcLength(contour, True)
            # the outline runs through the boundary pixels' centres: add the half pixel
            # rim back so a digital disc scores close to 1
            circularity = 4 * np.pi * area / (perimeter + np.pi) ** 2 if perimeter > 0 else 0.0
            if circularity < config.min_circularity:
                continue
        found = blob_centre(grey[y0:y1, x0:x1], mask, config.noise_sigmas, region)
        if found is None:
            continue
        cx, cy, peak, contrast, elongation = found
        if contrast < config.min_contrast or elongation > config.max_elongation:
            continue
        rows.append((cx + x0, cy + y0, area, peak, contrast))
    if not rows:
        return Detections.empty()
    a = np.array(rows, dtype=float)
    return Detections(a[:, :2].copy(), a[:, 2].copy(), a[:, 3].copy(), a[:, 4].copy())


def detect_stream(frames: Iterable[np.ndarray], config: DetectConfig) -> Iterator[Detections]:
    """Detections of each frame as the frames arrive (memory does not grow with length)."""
    for frame in frames:
        yield detect_markers(frame, config)
