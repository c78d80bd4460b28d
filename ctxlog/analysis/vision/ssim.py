"""Structural similarity (Wang et al. 2004), Gaussian-weighted, on float32 grey images.

11x11 window, sigma 1.5, C1 = (0.01 L)^2, C2 = (0.03 L)^2 with L the data range (255), computed
with ``cv2.GaussianBlur``, each image's border reflected (``BORDER_REFLECT``). Images are handled
in stacks of equal size laid out as one tall image, each padded above and below by the window's
half width (:func:`pad`), so that one blur of the stack gives every image's blur: no window
reaches a neighbour's rows, and the columns (left and right borders, and OpenCV's vector and
scalar column ranges) are those of the image alone, so the numbers are those of blurring each
image alone, bit for bit, with a few calls per stack instead of a dozen per image. The per-image
half (local mean, its square, local variance: :func:`moments`) is computed once per frame, since
a frame takes part in two pairs.
"""

from __future__ import annotations

import numpy as np

RADIUS = 5  # half width of the 11x11 window (px)

# a stack's record for SSIM: (padded images, local means, their squares, local variances), float32[n, ...]
Moments = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def pad(grey: np.ndarray) -> np.ndarray:
    """Grey images [n, h, w] (uint8 or float) -> float32[n, h + 10, w], each reflected at its top
    and bottom as ``cv2.BORDER_REFLECT`` does (``fedcba|abcdef``; as ``np.pad`` mode
    ``symmetric``), converted to float32 as they are copied in. The columns are left to the
    blur, which reflects them as it does for one image: padding them too would move the image's
    columns relative to OpenCV's vectorized and scalar ranges, and change the last bits of the
    columns past the last multiple of the vector width."""
    r = RADIUS
    n, h, w = np.shape(grey)
    if h < r:  # images shorter than the window's half width: np.pad's rule, reflected repeatedly
        return np.pad(np.asarray(grey, np.float32), ((0, 0), (r, r), (0, 0)), mode="symmetric")
    out = np.empty((n, h + 2 * r, w), np.float32)
    out[:, r:r + h] = grey
    out[:, :r] = out[:, 2 * r - 1:r - 1:-1]  # rows r-1 .. 0 above mirror image rows 0 .. r-1
    out[:, r + h:] = out[:, r + h - 1:h - 1:-1]  # and below, image rows h-1 .. h-r
    return out


def _blur(padded: np.ndarray) -> np.ndarray:
    """Gaussian blur of each image of a padded stack float32[n, H, w]: float32[n, H - 10, w]."""
    import cv2

    n, h, w = padded.shape
    out = cv2.GaussianBlur(np.ascontiguousarray(padded).reshape(n * h, w), (11, 11), 1.5,
                           borderType=cv2.BORDER_REFLECT)
    r = RADIUS
    return np.ascontiguousarray(out.reshape(n, h, w)[:, r:h - r])


def moments(padded: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(local mean, its square, local variance) of each image of a :func:`pad`-ded stack,
    float32[n, h, w] each."""
    mu = _blur(padded)
    mu2 = mu * mu
    var = _blur(padded * padded)
    var -= mu2
    return mu, mu2, var


def ssim_stack(a: Moments, b: Moments, data_range: float = 255.0) -> np.ndarray:
    """Mean SSIM of each pair ``a[k]``, ``b[k]`` of two stacks of equal image size, given their
    padded images and :func:`moments`: float64[n].

    The SSIM map ``(2 mu_a mu_b + C1)(2 cov + C2) / ((mu_a^2 + mu_b^2 + C1)(var_a + var_b + C2))``
    in float32, evaluated in place (scaling by 2 is exact, so ``mu_a mu_b`` serves both the
    covariance and the numerator), and each map's mean by ``numpy.mean`` (float32 pairwise sum)."""
    pa, mu_a, mu2_a, va = a
    pb, mu_b, mu2_b, vb = b
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    num = mu_a * mu_b
    cov = _blur(pa * pb)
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
    return num.reshape(len(num), -1).mean(axis=1).astype(np.float64)


def ssim(a: np.ndarray, b: np.ndarray, data_range: float = 255.0) -> float:
    """Mean Gaussian-weighted SSIM of two float32 grey images (in [-1, 1]; 0.0 when their shapes
    differ)."""
    if np.shape(a) != np.shape(b):
        return 0.0
    pa, pb = pad(np.asarray(a, np.float32)[None]), pad(np.asarray(b, np.float32)[None])
    return float(ssim_stack((pa, *moments(pa)), (pb, *moments(pb)), data_range)[0])


__all__ = ["RADIUS", "Moments", "moments", "pad", "ssim", "ssim_stack"]
