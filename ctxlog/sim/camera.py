"""The endoscope camera: a fixed oblique pinhole view of the scene, rendered with OpenCV.

Projection (documented in docs/simulator.md): the camera sits at ``EYE`` looking at ``TARGET``
(Raven base frame, metres, z up), with horizontal field of view ``FOV_DEG``. Camera axes:
forward ``f = normalize(TARGET - EYE)``, right ``r = normalize(f x z)``, down ``d = f x r``.
A point p has camera coordinates ``X = r.(p - EYE)``, ``Y = d.(p - EYE)``, ``Z = f.(p - EYE)`` and
pixel ``u = cx + fx X / Z``, ``v = cy + fx Y / Z`` with ``fx = (W / 2) / tan(FOV / 2)``,
``cx = W / 2``, ``cy = H / 2`` (square pixels, no distortion). :func:`project` implements it.

Scene: a textured table, the receptacle (open grey box), the obstacle (yellow post), the block
(saturated red, the only red thing in the scene), both instruments (shaft, wrist, two jaws) and
a shadow under the block. Each frame gets a lighting flicker, vignetting, Gaussian sensor noise
and JPEG compression.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .kinematics import RcmArm
from .task import MM, Scene

EYE = np.array([-110.0, 70.0, 200.0]) * MM
TARGET = np.array([-117.0, -38.0, 5.0]) * MM
FOV_DEG = 50.0
NEAR = 0.01

BLOCK_BGR = np.array([(30, 30, 235), (20, 20, 190), (25, 25, 160)], float)  # top, side, side
RECEPTACLE_BGR = np.array([(200, 190, 180), (160, 150, 140), (135, 125, 115)], float)
OBSTACLE_BGR = np.array([(70, 200, 225), (50, 160, 185), (40, 130, 150)], float)
SHAFT_BGR = (150, 150, 152)
SHAFT_DARK = (85, 85, 90)
JAW_BGR = (105, 110, 115)
SHAFT_RADIUS = 4.2 * MM
JAW_LENGTH = 9.0 * MM
WRIST_LENGTH = 7.0 * MM


@dataclass(frozen=True)
class Camera:
    """A pinhole camera (see the module docstring); sizes in pixels, positions in metres."""

    width: int = 640
    height: int = 480
    eye: tuple[float, float, float] = tuple(EYE)  # type: ignore[assignment]
    target: tuple[float, float, float] = tuple(TARGET)  # type: ignore[assignment]
    fov_deg: float = FOV_DEG

    @property
    def axes(self) -> np.ndarray:
        f = np.asarray(self.target) - np.asarray(self.eye)
        f /= np.linalg.norm(f)
        r = np.cross(f, [0.0, 0.0, 1.0])
        r /= np.linalg.norm(r)
        d = np.cross(f, r)
        return np.stack([r, d, f])  # rows: camera X, Y, Z axes in the world frame

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / np.tan(np.deg2rad(self.fov_deg) / 2.0)

    def to_camera(self, points_m: np.ndarray) -> np.ndarray:
        return (np.asarray(points_m, float).reshape(-1, 3) - np.asarray(self.eye)) @ self.axes.T

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixels float64[n, 2] (u right, v down) of world points float64[n, 3] (m)."""
        c = self.to_camera(points_m)
        z = np.maximum(c[:, 2], NEAR)
        return np.stack([self.width / 2.0 + self.fx * c[:, 0] / z,
                         self.height / 2.0 + self.fx * c[:, 1] / z], -1)


def project(points_m: np.ndarray, width: int = 640, height: int = 480) -> np.ndarray:
    """Project world points (m, Raven base frame) to pixels of the simulator's endoscope image."""
    return Camera(width, height).project(points_m)


def _box_faces(lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Faces (4 corners, outward normal, shade index 0 top / 1 x-sides / 2 y-sides)."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    c = np.array
    return [
        (c([[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]), c([0, 0, 1.0]), 0),
        (c([[x0, y0, z0], [x0, y1, z0], [x0, y1, z1], [x0, y0, z1]]), c([-1.0, 0, 0]), 1),
        (c([[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]]), c([1.0, 0, 0]), 1),
        (c([[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]]), c([0, -1.0, 0]), 2),
        (c([[x0, y1, z0], [x1, y1, z0], [x1, y1, z1], [x0, y1, z1]]), c([0, 1.0, 0]), 2),
    ]


class Renderer:
    """Renders frames of one scene at one resolution (deterministic for a seed)."""

    def __init__(self, scene: Scene, arms: tuple[RcmArm, RcmArm], *, width: int = 640,
                 height: int = 480, seed: int = 0, noise_sd: float = 2.5) -> None:
        self.scene = scene
        self.arms = arms
        self.cam = Camera(width, height)
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 7, width, height]))
        self.noise_sd = noise_sd
        self.background = self._background()
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        rr = ((xx - width / 2) ** 2 + (yy - height / 2) ** 2) / ((width / 2) ** 2 + (height / 2) ** 2)
        self.vignette = (1.0 - 0.35 * rr)[..., None]
        sc = scene
        t, half, w = sc.table_z, sc.receptacle_half, sc.receptacle_wall
        rx, ry = sc.receptacle_xy
        top = t + sc.receptacle_height
        self.static = [  # (lo, hi): the receptacle's floor and four walls
            (np.array([rx - half, ry - half, t]), np.array([rx + half, ry + half, t + w])),
            (np.array([rx - half - w, ry - half - w, t]), np.array([rx + half + w, ry - half, top])),
            (np.array([rx - half - w, ry + half, t]), np.array([rx + half + w, ry + half + w, top])),
            (np.array([rx - half - w, ry - half, t]), np.array([rx - half, ry + half, top])),
            (np.array([rx + half, ry - half, t]), np.array([rx + half + w, ry + half, top])),
        ]
        ox, oy = sc.obstacle_xy
        oh = sc.obstacle_half
        self.obstacle = (np.array([ox - oh, oy - oh, t]), np.array([ox + oh, oy + oh, t + sc.obstacle_height]))

    # -- static parts ------------------------------------------------------------------------

    def _background(self) -> np.ndarray:
        """The table (a procedural drape texture) warped into the view, the floor beyond it dark."""
        x0, x1, y0, y1 = -0.26, 0.02, -0.20, 0.10  # table extent (m)
        res = 0.0005
        tw, th = int((x1 - x0) / res), int((y1 - y0) / res)
        rng = np.random.default_rng(12345)
        base = np.empty((th, tw, 3), np.float32)
        base[:] = (120, 135, 95)  # BGR teal-green drape
        blot = cv2.resize(rng.normal(0, 1, (th // 40 + 1, tw // 40 + 1)).astype(np.float32), (tw, th),
                          interpolation=cv2.INTER_CUBIC)
        base *= (1.0 + 0.07 * blot)[..., None]
        fine = cv2.resize(rng.normal(0, 1, (th // 12 + 1, tw // 12 + 1)).astype(np.float32), (tw, th),
                          interpolation=cv2.INTER_CUBIC)
        base *= (1.0 + 0.03 * fine)[..., None]  # soft mottling of the drape
        tex = np.clip(base, 0, 255).astype(np.uint8)
        # Homography: texture pixel (col, row) -> table point (x, y, table_z) -> image pixel.
        src = np.array([[0, 0], [tw - 1, 0], [tw - 1, th - 1], [0, th - 1]], np.float32)
        world = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        pts = np.c_[world, np.full(4, self.scene.table_z)]
        dst = self.cam.project(pts).astype(np.float32)
        hmat = cv2.getPerspectiveTransform(src, dst)
        return cv2.warpPerspective(tex, hmat, (self.cam.width, self.cam.height),
                                   flags=cv2.INTER_LINEAR, borderValue=(40, 45, 50))

    # -- drawing -----------------------------------------------------------------------------

    def _poly(self, img: np.ndarray, pts3: np.ndarray, colour: tuple[float, ...]) -> None:
        c = self.cam.to_camera(pts3)
        if (c[:, 2] < NEAR).any():
            return
        px = self.cam.project(pts3)
        cv2.fillConvexPoly(img, np.round(px * 16).astype(np.int32), colour, cv2.LINE_AA, 4)

    def _box(self, img: np.ndarray, lo: np.ndarray, hi: np.ndarray, colours: np.ndarray) -> None:
        eye = np.asarray(self.cam.eye)
        for corners, normal, shade in _box_faces(lo, hi):
            if normal @ (eye - corners.mean(0)) <= 0:
                continue  # back face
            self._poly(img, corners, tuple(float(v) for v in colours[shade]))

    def _line(self, img: np.ndarray, a: np.ndarray, b: np.ndarray, colour: tuple[int, ...],
              radius_m: float) -> None:
        ca, cb = self.cam.to_camera(np.stack([a, b]))
        if ca[2] < NEAR and cb[2] < NEAR:
            return
        if ca[2] < NEAR:  # clip at the near plane
            a = a + (b - a) * (NEAR - ca[2]) / (cb[2] - ca[2])
        elif cb[2] < NEAR:
            b = b + (a - b) * (NEAR - cb[2]) / (ca[2] - cb[2])
        pa, pb = self.cam.project(np.stack([a, b]))
        zmid = float(self.cam.to_camera(0.5 * (a + b))[0, 2])
        th = max(1, round(2 * radius_m * self.cam.fx / max(zmid, NEAR)))
        p1 = np.round(np.clip(pa, -1e4, 1e4) * 16).astype(int)
        p2 = np.round(np.clip(pb, -1e4, 1e4) * 16).astype(int)
        cv2.line(img, tuple(p1), tuple(p2), colour, th, cv2.LINE_AA, 4)

    def _tool(self, img: np.ndarray, arm: RcmArm, tip: np.ndarray, grasper: float,
              jaw_axis: np.ndarray) -> None:
        u = tip - arm.rcm
        u /= np.linalg.norm(u)
        wrist = tip - u * (JAW_LENGTH + WRIST_LENGTH)
        jaw0 = tip - u * JAW_LENGTH
        far = arm.rcm - u * 0.05
        self._line(img, far, wrist, SHAFT_DARK, SHAFT_RADIUS * 1.1)
        self._line(img, far, wrist, SHAFT_BGR, SHAFT_RADIUS * 0.75)
        self._line(img, wrist, jaw0, JAW_BGR, SHAFT_RADIUS * 0.6)
        n = jaw_axis - (jaw_axis @ u) * u
        n /= max(np.linalg.norm(n), 1e-9)
        h = 0.5 * float(grasper)
        for sgn in (1.0, -1.0):
            end = jaw0 + JAW_LENGTH * (np.cos(h) * u + sgn * np.sin(h) * n)
            self._line(img, jaw0, end, JAW_BGR, 0.9 * MM)

    def _shadow(self, img: np.ndarray, block: np.ndarray) -> None:
        s = self.scene
        height = block[2] - (s.table_z + 0.5 * s.block_size)
        if height < 1 * MM:
            return
        r = 0.5 * s.block_size * (1.0 + height / 0.08)
        c = np.array([block[0] + 0.25 * height, block[1] + 0.15 * height, s.table_z + 1e-4])
        ring = c + r * np.c_[np.cos(np.linspace(0, 2 * np.pi, 16)), np.sin(np.linspace(0, 2 * np.pi, 16)),
                             np.zeros(16)]
        over = img.copy()
        cv2.fillConvexPoly(over, np.round(self.cam.project(ring) * 16).astype(np.int32),
                           (25, 30, 25), cv2.LINE_AA, 4)
        a = float(np.clip(0.45 - height * 3.0, 0.1, 0.45))
        cv2.addWeighted(over, a, img, 1 - a, 0, dst=img)

    def render(self, t_s: float, block: np.ndarray, left: tuple[np.ndarray, float, np.ndarray],
               right: tuple[np.ndarray, float, np.ndarray]) -> np.ndarray:
        """One BGR frame: block centre (m); per arm (tip m, grasper rad, jaw opening axis)."""
        img = self.background.copy()
        self._shadow(img, block)
        eye = np.asarray(self.cam.eye)
        half = 0.5 * self.scene.block_size
        floor, far, near, side0, side1 = [(lo, hi, RECEPTACLE_BGR) for lo, hi in self.static]
        blk = (block - half, block + half, BLOCK_BGR)

        def dist(s: tuple[np.ndarray, np.ndarray, np.ndarray]) -> float:
            return -float(np.linalg.norm(0.5 * (s[0] + s[1]) - eye))

        if bool(self.scene.in_receptacle_xy(block[:2])[0]) and block[2] < floor[1][2] + self.scene.receptacle_height:
            # inside the receptacle: floor, far and side walls, block, near wall
            groups = [[floor, far, side0, side1, blk, near], [(*self.obstacle, OBSTACLE_BGR)]]
            groups.sort(key=lambda g: dist(g[0]))
            solids = [s for g in groups for s in g]
        else:
            solids = sorted([far, near, side0, side1, (*self.obstacle, OBSTACLE_BGR), blk], key=dist)
            solids.insert(0, floor)
        for lo, hi, col in solids:
            self._box(img, lo, hi, col)
        tools = [(self.arms[0], *left), (self.arms[1], *right)]
        tools.sort(key=lambda a: -float(np.linalg.norm(a[1] - eye)))
        for arm, tip, g, axis in tools:
            self._tool(img, arm, tip, g, axis)
        gain = 1.0 + 0.025 * np.sin(2 * np.pi * 0.8 * t_s) + self.rng.normal(0, 0.012)
        f = img.astype(np.float32) * (self.vignette * np.float32(gain))
        f += self.rng.normal(0, self.noise_sd, f.shape).astype(np.float32)
        return np.clip(f, 0, 255).astype(np.uint8)


def encode_jpeg(img: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality),
                                         cv2.IMWRITE_JPEG_OPTIMIZE, 1])
    if not ok:
        raise RuntimeError("cv2.imencode failed to encode a JPEG frame")
    return buf.tobytes()


def block_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the block's colour (saturated red), as a bool mask: what a vision step thresholds."""
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return ((h <= 8) | (h >= 172)) & (s >= 150) & (v >= 70)
