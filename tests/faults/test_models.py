"""Fault models: values change exactly inside the window, nowhere else, input untouched."""

from __future__ import annotations

import numpy as np
import pytest

from ctxlog.faults import (
    FaultSpec,
    FaultSpecError,
    Window,
    apply_fault,
    grasper_force,
    resolve_window,
    sudden_jump,
    wrong_scale,
)

from .conftest import T0, labels, make_kin


def test_resolve_window_by_subtask_time_and_fraction():
    kin = make_kin()
    lab = labels(kin.t_ns)
    w = resolve_window(Window(subtask=2), kin, lab)
    assert (w.start_ns, w.end_ns, w.subtask_id) == (T0 + 800_000_000, T0 + 1_400_000_000, 2)
    assert w.subtask_name == "Grabbing the block"
    w = resolve_window(Window(subtask="moving up", offset_frac=0.5, duration_s=0.1), kin, lab)
    assert (w.start_ns, w.end_ns) == (T0 + 1_700_000_000, T0 + 1_800_000_000)
    w = resolve_window(Window(start_s=0.5, duration_s=0.25), kin)
    assert (w.start_ns, w.end_ns) == (T0 + 500_000_000, T0 + 750_000_000)
    w = resolve_window(Window(start_frac=0.5, end_frac=0.75), kin)
    span = int(kin.t_ns[-1]) + 1 - T0
    assert (w.start_ns, w.end_ns) == (T0 + round(0.5 * span), T0 + round(0.75 * span))
    with pytest.raises(FaultSpecError, match="not in the log"):
        resolve_window(Window(subtask="Dropping"), kin, lab)
    with pytest.raises(FaultSpecError, match="needs /labels/subtask"):
        resolve_window(Window(subtask=2), kin, None)
    with pytest.raises(FaultSpecError, match="empty"):
        resolve_window(Window(start_s=10.0, duration_s=1.0), kin)


def test_sudden_jump_exact_inside_untouched_outside():
    kin = make_kin()
    before = kin.copy()
    win = resolve_window(Window(start_s=0.5, duration_s=0.2), kin)  # samples 50..69
    out = sudden_jump(kin, win, 0.01, np.array([0.0, 0.0, 1.0]))
    inside = np.zeros(len(kin), bool)
    inside[50:70] = True
    np.testing.assert_array_equal(out.position[~inside], kin.position[~inside])
    np.testing.assert_allclose(out.position[inside] - kin.position[inside], [[0, 0, 0.01]] * 20)
    np.testing.assert_allclose(out.position_desired[inside] - kin.position_desired[inside],
                               [[0, 0, 0.01]] * 20)
    np.testing.assert_array_equal(out.grasper_angle, kin.grasper_angle)
    np.testing.assert_array_equal(out.joint_positions, kin.joint_positions)
    for name in kin.present:  # the input is not modified
        np.testing.assert_array_equal(getattr(kin, name), getattr(before, name))


def test_grasper_step_and_ramp():
    kin = make_kin()
    win = resolve_window(Window(start_s=1.0, duration_s=0.5), kin)  # samples 100..149
    step = grasper_force(kin, win, 0.1)
    assert (step.grasper_angle[100:150] == 0.1).all()
    assert (step.grasper_angle[:100] == 1.57).all() and (step.grasper_angle[150:] == 1.57).all()
    ramp = grasper_force(kin, win, 0.37, mode="ramp", ramp_s=0.2)  # reaches target after 20 samples
    g = ramp.grasper_angle
    assert g[100] == pytest.approx(1.57) and g[110] == pytest.approx(1.57 + (0.37 - 1.57) * 0.5)
    assert np.allclose(g[120:150], 0.37) and (g[150:] == 1.57).all() and (g[:100] == 1.57).all()
    assert (kin.grasper_angle == 1.57).all()


def test_wrong_scale_multiplies_increments_inside_window():
    kin = make_kin()
    win = resolve_window(Window(start_s=0.5, duration_s=0.5), kin)  # samples 50..99
    out = wrong_scale(kin, win, 2.0)
    np.testing.assert_array_equal(out.position[:50], kin.position[:50])
    d_in, d0 = np.diff(out.position[49:100], axis=0), np.diff(kin.position[49:100], axis=0)
    np.testing.assert_allclose(d_in, 2.0 * d0, atol=1e-15)
    # after the window the increments are normal again: the accumulated offset persists
    np.testing.assert_allclose(np.diff(out.position[99:], axis=0), np.diff(kin.position[99:], axis=0),
                               atol=1e-15)
    np.testing.assert_allclose(out.position[150] - kin.position[150], kin.position[99] - kin.position[49],
                               atol=1e-15)
    np.testing.assert_allclose(out.position_desired - kin.position_desired,
                               out.position - kin.position, atol=1e-15)


def test_spec_validation_roundtrip_and_seeded_direction():
    spec = FaultSpec("jump", 0.01, Window(subtask=2, duration_s=0.1), seed=7)
    d1, d2 = spec.unit_direction(), FaultSpec("jump", 0.01, Window(subtask=2), seed=7).unit_direction()
    np.testing.assert_array_equal(d1, d2)
    assert np.linalg.norm(d1) == pytest.approx(1.0)
    again = FaultSpec.from_dict(spec.to_dict())
    assert again.digest() == FaultSpec.from_dict(again.to_dict()).digest()
    np.testing.assert_allclose(again.unit_direction(), d1)
    for bad, msg in [(FaultSpec("melt", 1.0, Window(start_s=0)), "kind"),
                     (FaultSpec("grasper", 1.5, Window(start_s=0)), "outside"),
                     (FaultSpec("jump", 0.01, Window()), "exactly one"),
                     (FaultSpec("scale", -1.0, Window(start_s=0)), "factor")]:
        with pytest.raises(FaultSpecError, match=msg):
            bad.validate()
    kin = make_kin()
    out, win = apply_fault(kin, FaultSpec("grasper", 0.8, Window(subtask=3)), labels(kin.t_ns))
    assert (out.grasper_angle[140:] == 0.8).all() and (out.grasper_angle[:140] == 1.57).all()


def test_jump_with_rise_time_stays_inside_the_window():
    kin = make_kin()
    win = resolve_window(Window(start_s=0.5, duration_s=0.5), kin)  # samples 50..99
    out = sudden_jump(kin, win, 0.02, np.array([0.0, 1.0, 0.0]), rise_s=0.1)
    d = out.position[:, 1] - kin.position[:, 1]
    assert (d[:50] == 0).all() and (d[100:] == 0).all()
    assert d[50] == 0.0 and d[55] == pytest.approx(0.01)  # half way up the smoothstep
    assert np.allclose(d[60:89], 0.02) and 0 < d[95] < 0.02
    assert (np.diff(d[50:61]) > 0).all()
    spec = FaultSpec("jump", 0.02, Window(start_s=0.5, duration_s=0.5), mode="ramp", ramp_s=0.1,
                     direction=(0.0, 1.0, 0.0))
    np.testing.assert_array_equal(apply_fault(kin, spec)[0].position, out.position)
