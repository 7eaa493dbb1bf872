"""Structured-light (Kinect v1 style) depth noise applied to the renderer's noise-free depth.

The sensor measures disparity d = fx * b / z between the IR camera and a projector `b` metres to its right (+x in
the optical frame). What that implies, and what this model reproduces:
  * random disparity noise of constant size, so depth noise grows with z squared (about 1.5 mm at 1 m);
  * disparity quantised to 1/8 pixel, so depth comes in steps that also grow with z squared;
  * ragged object outlines (the correlation window blurs the edge: lateral jitter of the sampled pixel);
  * missing depth where the projector cannot see the surface the camera sees (projector shadow beside objects),
    at depth discontinuities, at grazing angles, outside the working range, and in random dropout specks.
Output: float32 metres, NaN = invalid (and `to_16uc1` for the 16UC1 millimetre form, 0 = invalid).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class StructuredLightNoise:
    baseline_m: float = 0.075
    disparity_noise_px: float = 0.06
    disparity_step_px: float = 1.0 / 8.0
    lateral_jitter_px: float = 0.45
    min_range_m: float = 0.4
    max_range_m: float = 3.5
    edge_jump_m: float = 0.012          # neighbouring depths differing by more than this (at 1 m) are an edge
    edge_drop_probability: float = 0.6
    grazing_cos: float = 0.12           # surfaces seen at more than ~83 degrees from the ray lose their depth
    dropout_probability: float = 0.003
    dropout_blobs: tuple[int, int] = (0, 4)

    def apply(self, depth_clean: np.ndarray, fx: float, rng: np.random.Generator) -> np.ndarray:
        """Noisy depth (float32 m, NaN invalid) from noise-free depth (float32 m, NaN = nothing hit)."""
        clean = np.asarray(depth_clean, dtype=np.float32)
        h, w = clean.shape
        valid = np.isfinite(clean) & (clean > 0)
        filled = np.where(valid, clean, 0.0).astype(np.float32)

        # lateral jitter: sample each pixel from a slightly displaced position (nearest), raggedising outlines
        jitter = rng.normal(0.0, self.lateral_jitter_px, size=(2, h, w)).astype(np.float32)
        grid_x, grid_y = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        sampled = cv2.remap(filled, grid_x + jitter[0], grid_y + jitter[1], interpolation=cv2.INTER_NEAREST,
                            borderMode=cv2.BORDER_REPLICATE)
        depth = sampled.astype(np.float64)
        present = depth > 0

        invalid = ~present
        invalid |= self._projector_shadow(np.where(present, depth, np.inf), fx)
        invalid |= self._edges(np.where(present, depth, np.nan), rng)
        invalid |= self._grazing(np.where(present, depth, np.nan), fx)
        invalid |= (depth < self.min_range_m) | (depth > self.max_range_m)
        invalid |= rng.random((h, w)) < self.dropout_probability
        invalid |= self._blobs(h, w, rng)

        # disparity noise and quantisation
        with np.errstate(divide='ignore', invalid='ignore'):
            disparity = fx * self.baseline_m / depth
            disparity = disparity + rng.normal(0.0, self.disparity_noise_px, size=(h, w))
            disparity = np.round(disparity / self.disparity_step_px) * self.disparity_step_px
            noisy = fx * self.baseline_m / disparity
        noisy[invalid | ~np.isfinite(noisy) | (disparity <= 0)] = np.nan
        return noisy.astype(np.float32)

    def _projector_shadow(self, depth: np.ndarray, fx: float) -> np.ndarray:
        """Pixels whose projector ray is blocked by a nearer surface further right in the same row.

        A point at column u with depth z is lit through projector column u - fx b / z. A nearer point to its right
        that maps to the same or a smaller projector column blocks it.
        """
        with np.errstate(divide='ignore'):
            projector_u = np.arange(depth.shape[1])[None, :] - fx * self.baseline_m / depth
        projector_u = np.where(np.isfinite(depth), projector_u, np.inf)
        right_min = np.minimum.accumulate(projector_u[:, ::-1], axis=1)[:, ::-1]
        blocked = np.full(depth.shape, False)
        blocked[:, :-1] = right_min[:, 1:] < projector_u[:, :-1] - 0.5
        return blocked

    def _edges(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Random loss of depth in a band of a few pixels at depth discontinuities (threshold scaled with z squared)."""
        d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
        kernel = np.ones((3, 3), np.uint8)
        local_max = cv2.dilate(d, kernel)
        masked = np.where(np.isfinite(depth), depth, 1e6).astype(np.float32)
        local_min = cv2.erode(masked, kernel)
        z = np.where(np.isfinite(depth), depth, 1.0)
        jump = (local_max - local_min) > self.edge_jump_m * z * z
        jump = cv2.dilate(jump.astype(np.uint8), kernel).astype(bool)  # the correlation window spans a few pixels
        return jump & (rng.random(depth.shape) < self.edge_drop_probability)

    def _grazing(self, depth: np.ndarray, fx: float) -> np.ndarray:
        """Surfaces nearly parallel to the viewing ray return no pattern."""
        z = np.where(np.isfinite(depth), depth, np.nan)
        dzdx = np.gradient(z, axis=1) * fx / z   # depth change per metre sideways
        dzdy = np.gradient(z, axis=0) * fx / z
        cos_angle = 1.0 / np.sqrt(1.0 + dzdx ** 2 + dzdy ** 2)
        with np.errstate(invalid='ignore'):
            return np.nan_to_num(cos_angle, nan=1.0) < self.grazing_cos

    def _blobs(self, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
        """A few small holes (specular highlights, absorbing patches)."""
        mask = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(self.dropout_blobs[0], self.dropout_blobs[1] + 1))):
            centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            axes = (int(rng.integers(2, 9)), int(rng.integers(2, 9)))
            cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        return mask.astype(bool)


def to_16uc1(depth_m: np.ndarray) -> np.ndarray:
    """float32 metres (NaN invalid) -> uint16 millimetres (0 invalid), the raw driver form (REP 118)."""
    d = np.asarray(depth_m, dtype=np.float64)
    mm = np.where(np.isfinite(d) & (d > 0), np.round(d * 1000.0), 0.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)
