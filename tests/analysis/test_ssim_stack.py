"""Video frames are analysed in stacks: every number equals the frame's analysed alone, and the
SSIM is the published one (checked against scipy's Gaussian filter, an implementation of its own)."""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from ctxlog.analysis.vision.frames import DecodedFrames, FrameSource, frame_records, grey_and_blocks
from ctxlog.analysis.vision.ssim import moments, pad, ssim, ssim_stack
from ctxlog.log import LogReader

CAM = "/camera/endoscope"


def _frames(sample_logs: Path, n: int = 40) -> list[np.ndarray]:
    """The first ``n`` frames of a sample log, decoded at half size (BGR, as the analysis does)."""
    with LogReader(sample_logs / "S2_T1.mcap") as r:
        data = [f.data for _, f in zip(range(n), r.frames(CAM), strict=False)]
    return [cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_REDUCED_COLOR_2) for d in data]


def _ssim_scipy(a: np.ndarray, b: np.ndarray) -> float:
    """Mean SSIM of Wang et al. (2004) in float64: 11x11 Gaussian window (sigma 1.5, radius 5),
    borders reflected, C1 = (0.01 * 255)^2, C2 = (0.03 * 255)^2."""
    a, b = a.astype(np.float64), b.astype(np.float64)

    def g(x: np.ndarray) -> np.ndarray:
        return gaussian_filter(x, 1.5, mode="reflect", truncate=5 / 1.5)

    mu_a, mu_b = g(a), g(b)
    va, vb, cov = g(a * a) - mu_a**2, g(b * b) - mu_b**2, g(a * b) - mu_a * mu_b
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    m = (2 * mu_a * mu_b + c1) * (2 * cov + c2) / ((mu_a**2 + mu_b**2 + c1) * (va + vb + c2))
    return float(m.mean())


def test_ssim_is_the_published_one(sample_logs: Path) -> None:
    imgs = _frames(sample_logs, 12)
    grey = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY).astype(np.float32) for i in imgs]
    got = [ssim(a, b) for a, b in itertools.pairwise(grey)]
    want = [_ssim_scipy(a, b) for a, b in itertools.pairwise(grey)]
    assert np.allclose(got, want, atol=2e-5), np.abs(np.subtract(got, want)).max()
    assert ssim(grey[0], grey[0]) == 1.0
    shifted = np.roll(grey[0], 7, axis=1)
    assert ssim(grey[0], shifted) < 0.9 * ssim(grey[0], grey[1])  # a jump of the scene drops it


@pytest.mark.parametrize("size", [None, (90, 72), (125, 90)])  # the sample's 96x72; widths not multiples of 8
def test_a_stack_gives_each_image_its_own_numbers(sample_logs: Path, size: tuple[int, int] | None) -> None:
    """One blur of the padded stack laid out as a tall image equals ``cv2.GaussianBlur`` of each
    image alone, bit for bit (no image's window reaches its neighbour's pixels, and each image's
    columns meet OpenCV's vector and scalar code as they do alone), and so do the grey image and
    the block seen."""
    imgs = _frames(sample_logs)
    if size is not None:
        imgs = [cv2.resize(i, size) for i in imgs]
    imgs[-1] = cv2.cvtColor(cv2.cvtColor(imgs[-1], cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)  # no red: no block
    grey, blocks = grey_and_blocks(np.stack(imgs))
    padded = pad(grey)
    mu, mu2, var = moments(padded)
    pairs = ssim_stack((padded[:-1], mu[:-1], mu2[:-1], var[:-1]), (padded[1:], mu[1:], mu2[1:], var[1:]))
    assert any(b[2] > 0 for b in blocks) and blocks[-1][2] == 0  # the block seen and hidden

    def blur(x: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)

    for k, img in enumerate(imgs):
        g1, b1 = grey_and_blocks(img[None])
        assert np.array_equal(g1[0], grey[k]) and np.array_equal(b1[0], blocks[k], equal_nan=True)
        alone = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        m = blur(alone)
        assert np.array_equal(alone, grey[k]) and np.array_equal(m, mu[k])
        assert np.array_equal(m * m, mu2[k]) and np.array_equal(blur(alone * alone) - m * m, var[k])
        if k:
            assert pairs[k - 1] == ssim(grey[k - 1], grey[k])


def test_frames_of_other_sizes_and_undecodable_ones(sample_logs: Path) -> None:
    """A stack holds images of one size: a frame of another size (a resolution change mid-video)
    or one that cannot be decoded is its own stack, and a pair across sizes has SSIM 0."""
    imgs: list[np.ndarray | None] = list(_frames(sample_logs, 8))
    imgs[3] = cv2.resize(imgs[3], (40, 30))  # type: ignore[arg-type]
    imgs[5] = None
    rec = frame_records(imgs)
    assert rec[3][0].stack[0].shape[1:] == (30 + 10, 40) and rec[5][1][2] == 0.0
    assert rec[0][0].stack is rec[7][0].stack and rec[3][0].stack is not rec[0][0].stack
    fr = DecodedFrames.__new__(DecodedFrames)
    fr.grey = {i: r[0] for i, r in enumerate(rec)}
    s = fr._ssim([(2, 3), (3, 4), (6, 7), (0, 7), (5, 5)])
    assert s[0] == 0.0 and s[1] == 0.0 and s[4] == 1.0  # two black 1x1 images are alike
    grey = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY).astype(np.float32) for i in imgs if i is not None]
    assert s[2] == ssim(grey[5], grey[6]) and s[3] == ssim(grey[0], grey[6])


def test_decoded_frames_in_any_order_and_pool(sample_logs: Path) -> None:
    """Frames decoded out of order, in pieces and on a pool give the SSIM of each pair alone."""
    from concurrent.futures import ThreadPoolExecutor

    flag = cv2.IMREAD_REDUCED_COLOR_2
    with LogReader(sample_logs / "S2_T1.mcap") as r, ThreadPoolExecutor(2) as pool:
        fr = DecodedFrames(FrameSource(r, CAM), flag, pool)
        fr.decode([30, 31, 32, 5, 6, 60])
        fr.decode(list(range(0, 12)))
        pairs = [(0, 1), (5, 6), (31, 32), (6, 60), (11, 30), (4, 5)]
        got = fr.ssim_pairs(pairs)
        data = FrameSource(r, CAM).read(sorted({i for p in pairs for i in p}))
    grey = {i: cv2.cvtColor(cv2.imdecode(np.frombuffer(d, np.uint8), flag), cv2.COLOR_BGR2GRAY).astype(np.float32)
            for i, d in data.items()}
    assert got == [ssim(grey[a], grey[b]) for a, b in pairs]


def test_a_frame_kept_for_later_does_not_keep_its_block(sample_logs: Path) -> None:
    """Dropping most frames of a decoding block copies the ones still held out of it (the block's
    memory goes), with the same SSIM; a block mostly still held stays as it is."""
    with LogReader(sample_logs / "S2_T1.mcap") as r:
        fr = DecodedFrames(FrameSource(r, CAM), cv2.IMREAD_REDUCED_COLOR_2)
        fr.decode(list(range(32)))  # 4 blocks of 8 frames
        assert len({id(h.stack) for h in fr.grey.values()}) == 4
        pairs = [(3, 20), (3, 4), (20, 21), (9, 10)]
        before = fr.ssim_pairs(pairs)
        block_of_9 = fr.grey[9].stack
        for i in range(32):
            if i not in (3, 4, 9, 10, 11, 12, 13, 20, 21):
                fr.drop(i)
        fr.decode([])
        assert all(len(fr.grey[i].stack[0]) == 1 for i in (3, 4, 20, 21))  # 2 of 8 held: copied out
        assert fr.grey[9].stack is block_of_9  # 5 of 8 held: left in its block
        assert fr.ssim_pairs(pairs) == before
        assert sorted(fr.grey) == [3, 4, 9, 10, 11, 12, 13, 20, 21] and len(fr.block) == 32
