"""Depth sensor noise models: `none`, `gaussian` (the paper's) and `kinect` (the default).

The kinect model follows the structured-light sensor's known error sources, each with its
parameters recorded in the sample:
- axial noise growing with depth, sigma(z) = a + b (z - z0)^2 (Nguyen, Izadi and Lovell 2012),
  correlated over a couple of pixels as the sensor's block matching makes it;
- sub-pixel lateral jitter: each pixel reads the scene at a position shifted by N(0, s) px;
- disparity quantisation: depth comes from disparity d = baseline * focal / z in steps of
  1/8 pixel, so depth takes discrete values that grow further apart with distance;
- holes at depth edges: where depth jumps, the projector's pattern is shadowed or smeared and
  pixels on the far side of the edge read nothing, each with a probability;
- no reading outside the working range.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from scipy.special import ndtri

GAUSSIAN = {"model": "gaussian", "sigma": 0.002}
KINECT = {
    "model": "kinect",
    "axial_a": 0.0012,
    "axial_b": 0.0019,
    "axial_z0": 0.4,
    "axial_correlation_px": 2.0,
    "lateral_sigma_px": 0.5,
    "baseline": 0.075,
    "focal_px": 580.0,
    "disparity_step_px": 0.125,
    "edge_jump": 0.015,
    "edge_hole_probability": 0.6,
    "min_range": 0.4,
    "max_range": 4.5,
}
MAX_MILLIMETRES = np.iinfo(np.uint16).max


def noise_parameters(model: str, width: int | None = None) -> dict[str, Any]:
    """The parameters a model runs with, as recorded in `Sample.noise`.

    The Kinect's disparity is measured on its 640-pixel-wide IR image; at other resolutions the
    focal length in pixels scales with the width, and so does the depth step it implies.
    """
    if model == "none":
        return {"model": "none"}
    if model == "gaussian":
        return dict(GAUSSIAN)
    if model == "kinect":
        params = dict(KINECT)
        if width is not None:
            params["focal_px"] = KINECT["focal_px"] * width / 640.0
        return params
    raise ValueError(f"unknown noise model {model!r}")


def apply_noise(depth: np.ndarray, params: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """Noisy float32 depth in metres (0 = no reading) from clean z-depth."""
    model = params["model"]
    if model == "none":
        return depth.copy()
    valid = depth > 0
    if model == "gaussian":
        noisy = depth + np.float32(params["sigma"]) * standard_normal(rng, depth.shape)
        return np.where(valid, np.maximum(noisy, 0), 0).astype(np.float32)
    if model == "kinect":
        return _kinect(depth, params, rng)
    raise ValueError(f"unknown noise model {model!r}")


def _kinect(depth: np.ndarray, p: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    z = _lateral_jitter(depth, p["lateral_sigma_px"], rng)
    keep = z > 0
    # axial noise, in place in float32: sigma(z) = a + b (z - z0)^2
    noise = z - np.float32(p["axial_z0"])
    noise *= noise
    noise *= np.float32(p["axial_b"])
    noise += np.float32(p["axial_a"])
    noise *= correlated_normal(rng, z.shape, p["axial_correlation_px"])
    z += noise
    z = quantise_disparity(z, p["baseline"], p["focal_px"], p["disparity_step_px"])
    holes = _edge_holes(depth, p["edge_jump"])
    holes[holes] = rng.random(int(holes.sum()), np.float32) < p["edge_hole_probability"]
    keep &= ~holes
    keep &= z >= p["min_range"]
    keep &= z <= p["max_range"]
    z[~keep] = 0
    return z


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float32 N(0, 1) deviates from 16 random bits each, by the inverse CDF at bin centres.

    Three times faster than numpy's float32 ziggurat; the 65536 levels (tails cut at 4.3
    sigma) are far finer than any depth sensor's noise is known.
    """
    count = int(np.prod(shape))
    return np.take(_NORMAL_TABLE, np.frombuffer(rng.bytes(2 * count), np.uint16)).reshape(shape)


def correlated_normal(
    rng: np.random.Generator, shape: tuple[int, ...], sigma_px: float
) -> np.ndarray:
    """N(0, 1) deviates correlated over about `sigma_px` pixels (0: independent).

    A structured-light sensor matches a window of its pattern per pixel, so neighbouring
    pixels share most of their error; white noise blurred by a Gaussian of this width and
    rescaled to unit variance (exactly: the kernel's squared weights sum to the variance it
    leaves) reproduces that.
    """
    white = standard_normal(rng, shape)
    if sigma_px <= 0:
        return white
    kernel = cv2.getGaussianKernel(2 * math.ceil(3 * sigma_px) + 1, sigma_px).astype(np.float32)
    blurred = cv2.sepFilter2D(white, -1, kernel, kernel, borderType=cv2.BORDER_REFLECT)
    blurred /= np.float32(np.sum(kernel**2))  # per-axis variance factor, squared, square-rooted
    return blurred


_NORMAL_TABLE = ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


def _lateral_jitter(depth: np.ndarray, sigma_px: float, rng: np.random.Generator) -> np.ndarray:
    """Each pixel reads the clean image at its centre shifted by N(0, sigma_px) pixels.

    With nearest-pixel reading (no blending across edges, as on the real sensor) only whether
    the shift rounds to -1, 0 or +1 matters, so the shifts are drawn from that discrete
    distribution by looking random bytes up in a table: far cheaper than normal deviates.
    """
    h, w = depth.shape
    table = _shift_table(sigma_px)
    shift = table[np.frombuffer(rng.bytes(2 * h * w), np.uint8)].reshape(2, h, w)
    cols, rows = _pixel_grid(h, w)
    return cv2.remap(
        depth, cols + shift[0], rows + shift[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE
    )


@lru_cache(maxsize=8)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))


@lru_cache(maxsize=8)
def _shift_table(sigma_px: float) -> np.ndarray:
    """256 entries of -1, 0, +1 in the proportions of round(N(0, sigma_px)), beyond +-1 clipped."""
    tail = 0.5 * math.erfc(0.5 / (sigma_px * math.sqrt(2.0)))  # P(shift > 0.5 px)
    n_side = round(256 * tail)
    return np.array([-1] * n_side + [0] * (256 - 2 * n_side) + [1] * n_side, dtype=np.float32)


def quantise_disparity(z: np.ndarray, baseline: float, focal: float, step: float) -> np.ndarray:
    """Depth as the sensor reports it: rounded to the nearest disparity step (0 stays 0)."""
    scale = np.float32(baseline * focal / step)  # depth times disparity in steps
    with np.errstate(divide="ignore"):
        steps = scale / z
    np.rint(steps, out=steps)
    np.maximum(steps, 1, out=steps)
    out = scale / steps
    out[z <= 0] = 0
    return out


def _edge_holes(depth: np.ndarray, jump: float) -> np.ndarray:
    """Pixels on the far side of a depth discontinuity larger than `jump`."""
    near = cv2.erode(np.where(depth > 0, depth, np.inf).astype(np.float32), np.ones((3, 3)))
    return (depth - near) > jump


def to_millimetres(depth: np.ndarray) -> np.ndarray:
    """uint16 millimetres (ROS REP 118), 0 = no reading, clipped to the type's range."""
    mm = np.rint(depth.astype(np.float64) * 1000.0)
    return np.clip(mm, 0, MAX_MILLIMETRES).astype(np.uint16)
