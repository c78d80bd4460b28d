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
    var = _gauss(a * a)
    var -= mu2
    return a, mu, mu2, var


def ssim_of_moments(ma: Moments, mb: Moments, data_range: float = 255.0) -> float:
    """Mean SSIM of two images given their :func:`moments` (0.0 when the shapes differ).

    The SSIM map ``(2 mu_a mu_b + C1)(2 cov + C2) / ((mu_a^2 + mu_b^2 + C1)(var_a + var_b + C2))``
    in float32, evaluated in place (scaling by 2 is exact, so ``mu_a mu_b`` serves both the
    covariance and the numerator), and its mean by ``numpy.mean`` (float32 pairwise sum)."""
    a, mu_a, mu2_a, va = ma
    b, mu_b, mu2_b, vb = mb
    if a.shape != b.shape:
        return 0.0
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    num = mu_a * mu_b
    cov = _gauss(a * b)
    cov -= num
    num *= 2
    num += c1
    cov *= 2
    cov += c2
    num *= cov
    den = mu2_a + mu2_b
    den += c1
    var = va + vb
    var += c2
    den *= var
    num /= den
    return float(np.mean(num))


def ssim(a: np.ndarray, b: np.ndarray, data_range: float = 255.0) -> float:
    """Mean Gaussian-weighted SSIM of two float32 grey images of the same shape (in [-1, 1])."""
    return ssim_of_moments(moments(a), moments(b), data_range)


__all__ = ["Moments", "moments", "ssim", "ssim_of_moments"]
