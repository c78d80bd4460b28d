"""Human-like trajectories of the block transfer, per subject, generated with numpy.

A demonstration is planned as a few dozen knots (times and positions): each reach is a
minimum-jerk movement towards a noisy aim point, followed by corrective sub-movements and,
sometimes, a hesitation. The piecewise minimum-jerk path is blended with a Gaussian kernel (so
sub-movements overlap), then 8-12 Hz physiological tremor and a slow drift are added, the
controller's lag gives the measured position, and the joints come from the RCM inverse
kinematics. Only the planning of knots is a Python loop; the 1 kHz signals are vectorized.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import butter, sosfiltfilt

from ..log import Kinematics
from .kinematics import RcmArm, quat_from_matrix
from .task import (
    BLOCK_X_RANGE,
    BLOCK_Y_RANGE,
    CONTROL_HZ,
    DROP_Z_RANGE,
    GRASP_Z_RANGE,
    GRASPER_CLOSED,
    GRASPER_OPEN,
    GRASPER_PRESHAPE,
    MEDIAN_FRACTIONS,
    MM,
    START_POS,
    T0_NS,
    UP_Z,
    Scene,
    Subject,
    subject,
)

LEFT_NOMINAL = np.array([-120.0, -40.0, -10.0]) * MM
RIGHT_IDLE = np.array([-58.0, 12.0, 22.0]) * MM
TOOL_JOINT_RESOLUTION = 2e-4  # rad: encoder resolution of the tool roll and wrist (~0.01 deg)
RIGHT_EXCURSION = np.array([-100.0, -8.0, 38.0]) * MM


def arms(scene: Scene) -> tuple[RcmArm, RcmArm]:
    """The left and right RCM arms of a scene."""
    return (RcmArm.build(np.asarray(scene.left_rcm), LEFT_NOMINAL),
            RcmArm.build(np.asarray(scene.right_rcm), RIGHT_IDLE))


@dataclass
class Demo:
    """A generated demonstration: both arms (SI), per-sample subtask ids, the scene, and the plan."""

    left: Kinematics
    right: Kinematics
    subtask: np.ndarray  # int64[n], subtask id per sample
    scene: Scene
    subject: int
    trial: int
    seed: int
    boundaries_s: list[float] = field(default_factory=list)  # subtask start times (s)


def minjerk(t: np.ndarray, tk: np.ndarray, pk: np.ndarray) -> np.ndarray:
    """Piecewise minimum-jerk interpolation of knots (tk seconds, pk values [m, d]) at times t."""
    tk = np.asarray(tk, float)
    pk = np.asarray(pk, float).reshape(len(tk), -1)
    i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
    dt = tk[i + 1] - tk[i]
    s = np.clip((t - tk[i]) / np.where(dt > 0, dt, 1.0), 0.0, 1.0)
    h = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    return pk[i] + (pk[i + 1] - pk[i]) * h[:, None]


def band_noise(rng: np.random.Generator, n: int, lo_hz: float, hi_hz: float, rms: float,
               dims: int = 3) -> np.ndarray:
    """Zero-phase band-limited Gaussian noise [n, dims] with the given RMS."""
    sos = butter(2, [lo_hz, hi_hz], btype="bandpass", fs=CONTROL_HZ, output="sos")
    x = sosfiltfilt(sos, rng.standard_normal((n + 2000, dims)), axis=0)[1000:-1000]
    return x * (rms / max(float(x.std()), 1e-12))


def slow_noise(rng: np.random.Generator, n: int, cutoff_hz: float, rms: float,
               dims: int = 3) -> np.ndarray:
    sos = butter(2, cutoff_hz, btype="lowpass", fs=CONTROL_HZ, output="sos")
    x = sosfiltfilt(sos, rng.standard_normal((n + 4000, dims)), axis=0)[2000:-2000]
    return x * (rms / max(float(x.std()), 1e-12))


class _Plan:
    """Knots of one signal, appended in time order."""

    def __init__(self, t0: float, p0: np.ndarray) -> None:
        self.t = [t0]
        self.p = [np.asarray(p0, float)]

    def to(self, t: float, p: np.ndarray) -> None:
        self.t.append(max(t, self.t[-1] + 1e-3))
        self.p.append(np.asarray(p, float))

    def hold(self, t: float) -> None:
        self.to(t, self.p[-1])

    @property
    def last(self) -> np.ndarray:
        return self.p[-1]


def _reach(plan: _Plan, rng: np.random.Generator, sub: Subject, t_start: float, t_end: float,
           target: np.ndarray, *, aim_scale: float = 2.5, arc: bool = True,
           zmin: float | None = None) -> None:
    """A reach from the plan's last point to ``target`` within [t_start, t_end]:
    a primary min-jerk movement to a noisy aim point (with an arc and maybe a pause), then
    corrective sub-movements that shrink the error."""
    p0 = plan.last.copy()
    dur = t_end - t_start
    n_corr = int(min(rng.poisson(sub.corrections), 3))
    err = rng.normal(0.0, sub.waypoint_sd * aim_scale, 3)
    corr_d = rng.uniform(0.12, 0.3, n_corr)
    primary = max(dur - corr_d.sum(), 0.5 * dur)
    corr_d *= (dur - primary) / max(corr_d.sum(), 1e-9) if n_corr else 0.0
    aim = target + (err if n_corr else err * 0.2)
    delta = aim - p0
    dist = float(np.linalg.norm(delta))
    t = t_start
    if arc and dist > 5 * MM:
        # Via point at ~half way, lifted and bowed sideways (the subject's path style).
        side = np.cross(delta / dist, [0.0, 0.0, 1.0])
        side /= max(np.linalg.norm(side), 1e-9)
        k = rng.uniform(0.4, 0.6)
        scale = min(1.0, dist / (60 * MM))
        via = p0 + k * delta + scale * (sub.arc_height * rng.uniform(0.6, 1.3) * np.array([0, 0, 1.0])
                                        + sub.arc_lateral * rng.uniform(0.5, 1.5) * side)
        if rng.random() < sub.hesitation_p:
            pause = rng.uniform(0.08, 0.3)
            move = primary - pause
            plan.to(t + move * k, via)
            plan.hold(t + move * k + pause)
        else:
            plan.to(t + primary * k, via)
    plan.to(t_start + primary, aim)
    t = t_start + primary
    for j in range(n_corr):
        err = err * rng.uniform(0.15, 0.45)
        p = target + (err if j < n_corr - 1 else 0.0)
        if zmin is not None:
            p[2] = max(p[2], zmin)
        t += corr_d[j]
        plan.to(t, p)
    if not n_corr:
        plan.to(t_end, target)


def segment_times(sub: Subject, rng: np.random.Generator) -> tuple[float, np.ndarray]:
    """Total duration (s) and the subtask start times (s) of one trial."""
    total = sub.duration_s * float(np.exp(rng.normal(0.0, sub.duration_sd)))
    frac = MEDIAN_FRACTIONS * np.asarray(sub.fraction_bias) * np.exp(rng.normal(0.0, 0.12, 7))
    frac /= frac.sum()
    starts = np.r_[0.0, np.cumsum(frac)[:-1]] * total
    return total, starts


def trial_scene(rng: np.random.Generator) -> Scene:
    """The scene of one trial: the block lies somewhere in the study's range."""
    sc = Scene()
    x = rng.uniform(*BLOCK_X_RANGE)
    y = rng.uniform(*BLOCK_Y_RANGE)
    sc.block_centre = [float(x), float(y), sc.table_z + 0.5 * sc.block_size]
    return sc


def demonstration(subject_id: int, trial: int, seed: int, *, scene: Scene | None = None) -> Demo:
    """Generate one fault-free demonstration of ``subject_id`` (deterministic for ``seed``)."""
    sub = subject(subject_id)
    ss = np.random.SeedSequence([seed, subject_id, trial])
    r_plan, r_noise, r_right, r_clock = (np.random.default_rng(s) for s in ss.spawn(4))
    if scene is None:
        scene = trial_scene(r_plan)
    total, b = segment_times(sub, r_plan)
    n = round(total * CONTROL_HZ)
    t = np.arange(n) / CONTROL_HZ
    b_end = np.r_[b[1:], total]
    lag = r_plan.normal(0.0, 0.04, 7)  # annotators' boundaries vs motion onsets
    on = np.clip(b + lag, 0.0, total)
    on[0] = 0.0

    blk = scene.block0
    rxy = np.asarray(scene.receptacle_xy)
    p_start = START_POS + r_plan.normal(0, 1.5 * MM, 3)
    grasp = np.array([blk[0] + r_plan.normal(0, 1.2 * MM), blk[1] + r_plan.normal(0, 1.0 * MM),
                      np.clip(blk[2] + r_plan.normal(0, 1.3 * MM), *GRASP_Z_RANGE)])
    pre = grasp + np.array([0, 0, r_plan.uniform(8, 15) * MM])
    f_up = r_plan.uniform(0.55, 0.85)
    up = np.array([grasp[0] + f_up * (rxy[0] - grasp[0]), grasp[1] + f_up * (rxy[1] - grasp[1]),
                   UP_Z + r_plan.normal(0, 1.5 * MM)])
    drop = np.array([rxy[0] + r_plan.normal(0, 0.8 * MM), rxy[1] + r_plan.normal(0, 1.0 * MM),
                     r_plan.uniform(*DROP_Z_RANGE)])
    end = drop + np.array([r_plan.uniform(8, 20), r_plan.uniform(0, 8), r_plan.uniform(3, 10)]) * MM

    pl = _Plan(0.0, p_start)
    pl.to(on[1] * 0.5, p_start + r_plan.normal(0, 0.3 * MM, 3))
    pl.to(on[1], p_start + r_plan.normal(0, 0.3 * MM, 3))
    # 1 Moving to the block: reach above it, then descend.
    d1 = b_end[1] - on[1]
    _reach(pl, r_plan, sub, on[1], on[1] + 0.68 * d1, pre)
    _reach(pl, r_plan, sub, on[1] + 0.68 * d1, b_end[1] + lag[2] * 0.5, grasp, aim_scale=0.6,
           arc=False, zmin=GRASP_Z_RANGE[0])
    # 2 Grabbing: small adjustments at the block while the jaws close.
    d2 = b_end[2] - b[2]
    for k in range(int(r_plan.integers(1, 3))):
        adj = grasp + r_plan.normal(0, 0.6 * MM, 3) * (0.5 if k else 1.0)
        adj[2] = np.clip(adj[2], *GRASP_Z_RANGE)
        pl.to(b[2] + d2 * (0.25 + 0.3 * k), adj)
    pl.to(b[2] + 0.85 * d2, grasp)
    pl.hold(on[3])
    # 3 Moving up (mostly vertical first), 4 to the receptacle, 5 drop, 6 retract.
    lift = grasp + np.array([0, 0, r_plan.uniform(12, 20) * MM])
    d3 = b_end[3] - on[3]
    pl.to(on[3] + 0.4 * d3, lift)
    pl.to(b_end[3], up)
    _reach(pl, r_plan, sub, on[4], b_end[4], drop, aim_scale=1.5)
    d5 = b_end[5] - b[5]
    pl.to(b[5] + 0.5 * d5, drop + r_plan.normal(0, 0.4 * MM, 3))
    pl.to(on[6], drop + r_plan.normal(0, 0.4 * MM, 3))
    d6 = total - on[6]
    pl.to(on[6] + 0.6 * d6, end)
    pl.to(total, end + r_plan.normal(0, 0.5 * MM, 3))

    pos_d = minjerk(t, np.array(pl.t), np.array(pl.p))
    pos_d = gaussian_filter1d(pos_d, sub.smooth_s * CONTROL_HZ, axis=0, mode="nearest")
    pos_d += band_noise(r_noise, n, sub.tremor_hz - 2.0, sub.tremor_hz + 2.0, sub.tremor)
    pos_d += slow_noise(r_noise, n, 0.5, 0.25 * MM)

    # Grasper: open, pre-shape while approaching, close at the block, open to drop.
    d1g = b_end[1] - on[1]
    g_open = GRASPER_OPEN - abs(r_plan.normal(0, 0.01))
    gk_t = [0.0, on[1] + 0.55 * d1g, b_end[1]]
    gk_p = [g_open, g_open, GRASPER_PRESHAPE + r_plan.normal(0, 0.02)]
    c0 = b[2] + d2 * r_plan.uniform(0.05, 0.2)
    gk_t += [c0, c0 + sub.close_speed * d2 * 0.8]
    gk_p += [gk_p[-1], GRASPER_CLOSED]
    o0 = b[5] + d5 * r_plan.uniform(0.1, 0.25)
    g_drop = sub.drop_open + r_plan.normal(0, 0.015)
    gk_t += [o0, o0 + d5 * r_plan.uniform(0.4, 0.6), total]
    gk_p += [GRASPER_CLOSED, g_drop, g_drop + r_plan.normal(0, 0.02)]
    grasper = minjerk(t, np.array(gk_t), np.array(gk_p))[:, 0]
    grasper = gaussian_filter1d(grasper, 0.015 * CONTROL_HZ, mode="nearest")
    openness = np.clip((grasper - GRASPER_CLOSED) / (GRASPER_OPEN - GRASPER_CLOSED), 0, 1)
    grasper = grasper + openness * band_noise(r_noise, n, sub.tremor_hz - 2, sub.tremor_hz + 2,
                                              0.004, 1)[:, 0]
    grasper[openness == 0] = GRASPER_CLOSED

    roll = r_plan.normal(0.3, 0.2) + slow_noise(r_noise, n, 0.3, 0.05, 1)[:, 0]
    wrist = r_plan.normal(0.2, 0.1) + slow_noise(r_noise, n, 0.3, 0.04, 1)[:, 0]
    arm_l, arm_r = arms(scene)
    t_ns = clock(subject_id, trial, n, r_clock)
    left = assemble(arm_l, t_ns, pos_d, grasper, roll, wrist)

    # Right arm: mostly idle with a slow drift, sometimes a slow excursion across the view.
    pr = RIGHT_IDLE + r_right.normal(0, 2 * MM, 3)
    rk = _Plan(0.0, pr)
    if r_right.random() < 0.3:
        ts = r_right.uniform(0.15, 0.6) * total
        dur = r_right.uniform(1.6, 2.4)
        rk.to(ts, pr)
        rk.to(ts + 0.45 * dur, RIGHT_EXCURSION + r_right.normal(0, 4 * MM, 3))
        rk.hold(ts + 0.55 * dur)
        rk.to(ts + dur, pr + r_right.normal(0, 2 * MM, 3))
    rk.to(total, rk.last + r_right.normal(0, 0.2 * MM, 3))
    pos_r = minjerk(t, np.array(rk.t), np.array(rk.p))
    pos_r += slow_noise(r_right, n, 0.03, 0.08 * MM)
    g_r = np.round(0.9 + slow_noise(r_right, n, 0.05, 0.01, 1)[:, 0], 3)
    # No hand on it: no tremor, and the encoders mostly read the same micrometre.
    right = assemble(arm_r, t_ns, pos_r, g_r, np.full(n, -0.2), np.full(n, 0.1))

    ids = np.searchsorted(b, t, side="right") - 1
    return Demo(left, right, ids.astype(np.int64), scene, subject_id, trial, seed,
                [float(x) for x in b])


def clock(subject_id: int, trial: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Deterministic 1 kHz sample stamps (ns): the control loop's 1 ms steps (the receive
    times in the raw CSV carry the transport jitter)."""
    t0 = T0_NS + (subject_id * 31 + trial) * 600 * 10**9 + int(rng.integers(0, 1000)) * 1_000_000
    return t0 + np.arange(n, dtype=np.int64) * 1_000_000


def assemble(arm: RcmArm, t_ns: np.ndarray, pos_d: np.ndarray, grasper: np.ndarray,
             roll: np.ndarray, wrist: np.ndarray, lag_samples: int = 6) -> Kinematics:
    """Kinematics of one arm from its commanded path: the measured position is the command
    delayed by the controller's tracking lag (``lag_samples`` ms); both are integer
    micrometres like Raven ``pos``. Joints (float32 like Raven ``jpos``) come from the inverse
    kinematics of the measured position, the orientation from the joints."""
    pos = np.concatenate([np.repeat(pos_d[:1], lag_samples, 0), pos_d[:-lag_samples]])
    return kinematics_from_path(arm, t_ns, pos, pos_d, grasper, roll, wrist)


def kinematics_from_path(arm: RcmArm, t_ns: np.ndarray, pos: np.ndarray, pos_d: np.ndarray,
                         grasper: np.ndarray, roll: np.ndarray, wrist: np.ndarray) -> Kinematics:
    """Quantize like the Raven state and derive joints and orientation.

    Positions are rounded to whole micrometres (Raven ``pos`` is int32 um), then every value is
    stored at float32 precision (Raven's angles are float32); this also keeps the logs small.
    """
    pos = _f32(np.round(np.asarray(pos) * 1e6) / 1e6)
    pos_d = _f32(np.round(np.asarray(pos_d) * 1e6) / 1e6)
    g = _f32(grasper)
    q = arm.inverse(pos, roll, wrist, g)
    q[:, 4:6] = np.round(q[:, 4:6] / TOOL_JOINT_RESOLUTION) * TOOL_JOINT_RESOLUTION
    q = _f32(q)
    quat = _f32(quat_from_matrix(arm.rotation(q)))
    return Kinematics(t_ns=t_ns, position=pos, orientation=quat, joint_positions=q,
                      grasper_angle=g, position_desired=pos_d)


def _f32(a: np.ndarray) -> np.ndarray:
    """Round to float32 precision (the Raven state's float32/int32 resolution), kept as float64."""
    return np.asarray(a, np.float64).astype(np.float32).astype(np.float64)


def roll_wrist(arm: RcmArm, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
    """Tool roll and wrist angles of a kinematics record (from its joints, else zeros)."""
    if kin.joint_positions is not None and kin.joint_positions.shape[1] >= 6:
        return kin.joint_positions[:, 4].copy(), kin.joint_positions[:, 5].copy()
    return np.zeros(len(kin)), np.zeros(len(kin))
