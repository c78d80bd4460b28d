"""Structural similarity (Wang et al. 2004), Gaussian-weighted, on float32 grey images.

11x11 window, sigma 1.5, C1 = (0.01 L)^2, C2 = (0.03 L)^2 with L the data range (255), computed
with ``cv2.GaussianBlur`` (border reflected). The per-image half (local mean, its square, local
variance: :func:`moments`) is computed once per frame, since a frame takes part in two pairs.
"""

from __future__ import annotations

import numpy as np

Moments = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # image, mean, mean^2, variance


def _gauss(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(img, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)


def moments(a: np.ndarray) -> Moments:
    """(image, local mean, its square, local variance) of one float32 grey image."""
    mu = _gauss(a)
    mu2 = mu * mu
    return a, mu, mu2, _gauss(a * a) - mu2


def ssim_of_moments(ma: Moments, mb: Moments, data_range: float = 255.0) -> float:
    """Mean SSIM of two images given their :func:`moments` (0.0 when the shapes differ)."""
    a, mu_a, mu2_a, va = ma
    b, mu_b, mu2_b, vb = mb
    if a.shape != b.shape:
        return 0.0
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    cov = _gauss(a * b) - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu2_a + mu2_b + c1) * (va + vb + c2)
    return float(np.mean(num / den))


def ssim(a: np.ndarray, b: np.ndarray, data_range: float = 255.0) -> float:
    """Mean Gaussian-weighted SSIM of two float32 grey images of the same shape (in [-1, 1])."""
    return ssim_of_moments(moments(a), moments(b), data_range)


__all__ = ["Moments", "moments", "ssim", "ssim_of_moments"]
