"""Fault injection: pure fault models on kinematics, and faulty logs with their ground truth.

Knows nothing of the detector (never imports ctxlog.analysis); may replay through ctxlog.sim.
"""

from .inject import (
    FaultInjectionError,
    InjectionResult,
    fault_record,
    faulty_kinematics,
    inject,
)
from .models import (
    FAULT_KINDS,
    FaultSpec,
    FaultSpecError,
    ResolvedWindow,
    Window,
    apply_fault,
    grasper_force,
    resolve_window,
    sudden_jump,
    wrong_scale,
)

__all__ = [
    "FAULT_KINDS",
    "FaultInjectionError",
    "FaultSpec",
    "FaultSpecError",
    "InjectionResult",
    "ResolvedWindow",
    "Window",
    "apply_fault",
    "fault_record",
    "faulty_kinematics",
    "grasper_force",
    "inject",
    "resolve_window",
    "sudden_jump",
    "wrong_scale",
]
