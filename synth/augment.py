"""Image-space randomisation of a rendered frame: background, light colour/intensity, colour jitter, noise.

    >>> rgb = augment(frame.rgb, frame.seg < 0, rng, scene.background_rgb)

PyBullet's EGL renderer honours only the light *direction* (set in the scene), so the light's
colour and intensity are applied here, as a per-channel gain on the whole image, together with
brightness, contrast, gamma, a small hue shift (±4°: gear0 and gear2 share one mesh and differ
only in colour, red vs blue, so the hue must stay recognisable), saturation, Gaussian noise and,
sometimes, a slight blur.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

NOISE_PAD = 64


@lru_cache(maxsize=4)
def _noise_bank(shape: tuple[int, ...]) -> np.ndarray:
    """Unit Gaussian noise a little larger than the image, the same in every process (fixed seed):
    an image takes a random crop of it (18 ms → 1 ms; the crops' overlap does not matter here)."""
    h, w, ch = shape
    return np.random.default_rng(20260101).standard_normal((h + NOISE_PAD, w + NOISE_PAD, ch), dtype=np.float32)


def background(rng: np.random.Generator, shape: tuple[int, int], base_rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: a plain colour, a vertical gradient or smooth blotches."""
    h, w = shape
    kind = rng.integers(3)
    if kind == 0:
        low = np.asarray(base_rgb, float).reshape(1, 1, 3)
    elif kind == 1:
        t = np.linspace(0, 1, 16)[:, None, None]
        low = (1 - t) * base_rgb + t * rng.uniform(0, 1, 3)
    else:
        low = rng.uniform(0, 1, (int(rng.integers(2, 6)), int(rng.integers(2, 6)), 3))
    img = cv2.resize((low * 255).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(img, 0, 255).astype(np.uint8)


def augment(rgb: np.ndarray, background_mask: np.ndarray, rng: np.random.Generator,
            background_rgb: np.ndarray) -> np.ndarray:
    """Randomised copy of ``rgb`` (H, W, 3) uint8; ``background_mask`` (H, W) bool: pixels that hit nothing.

    Done with lookup tables on uint8 (≈ 10 ms at 640x480 instead of ≈ 60 ms in float)."""
    img = rgb.copy()
    if background_mask.any():
        cv2.copyTo(background(rng, img.shape[:2], background_rgb), background_mask.astype(np.uint8), img)
    # light colour (per-channel tint) and intensity (gain), contrast about the mean, gamma: one LUT per channel
    tint = rng.uniform(0.85, 1.15, 3)
    a = rng.uniform(0.7, 1.4) * tint / tint.mean()
    k = rng.uniform(0.7, 1.3)
    gamma = rng.uniform(0.8, 1.25)
    mean = float(np.dot(a, np.asarray(cv2.mean(img)[:3]))) / 3 / 255
    x = np.arange(256, dtype=np.float64)[:, None] / 255
    lut = np.clip((x * a - mean) * k + mean, 0, 1) ** gamma
    img = cv2.LUT(img, (lut * 255 + 0.5).astype(np.uint8).reshape(256, 1, 3))
    # hue (±2 OpenCV units = ±4°) and saturation
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    h_lut = ((np.arange(256) + int(rng.integers(-2, 3))) % 180).astype(np.uint8)
    s_lut = np.clip(np.arange(256) * rng.uniform(0.7, 1.3), 0, 255).astype(np.uint8)
    hsv[..., 0] = cv2.LUT(hsv[..., 0], h_lut)
    hsv[..., 1] = cv2.LUT(hsv[..., 1], s_lut)
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    sigma = rng.uniform(0, 6.0)  # sensor noise, grey levels
    if sigma > 0.5:
        bank = _noise_bank(img.shape)
        dv, du = int(rng.integers(NOISE_PAD + 1)), int(rng.integers(NOISE_PAD + 1))
        noise = bank[dv:dv + img.shape[0], du:du + img.shape[1]] * np.float32(sigma)
        img = cv2.add(img, noise, dtype=cv2.CV_8U)
    if rng.random() < 0.2:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.2))
    return img
