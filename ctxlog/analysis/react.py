"""Time to react: for each failure, the earliest violation before it in the same attempt.

An attempt runs from the log start (or the previous failure) to the failure. The earliest
violation that starts inside it (at or before the failure time) gives the warning a monitor
would have raised; the time to react is ``failure time - violation start`` in seconds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from ..log.names import Key
from .violations import Violation
from .vision import Failure


@dataclass
class Reaction:
    """Warning lead time of one failure on one decoding of the context (offline / causal)."""

    failure: Failure
    violation: Violation
    seconds: float
    decoding: str

    def metadata(self) -> dict[str, str]:
        v = self.violation
        return {"seconds": f"{self.seconds:.4f}", "failure_type": self.failure.type,
                "failure_method": self.failure.method, "parameter": v.parameter, "arm": v.arm,
                "subtask_name": v.subtask_name, "bound": v.bound, Key.DECODING: self.decoding}

    def to_dict(self) -> dict[str, Any]:
        return {"seconds": self.seconds, Key.DECODING: self.decoding, "failure": self.failure.to_dict(),
                "violation": asdict(self.violation)}


def times_to_react(failures: list[Failure], violations: list[Violation], *, start_ns: int,
                   merge_ns: int = 0) -> list[Reaction]:
    """One Reaction per (failure, decoding) that has a preceding violation in its attempt.

    Failures closer than ``merge_ns`` to the previous one belong to the same attempt (two
    detectors seeing the same event).
    """
    out: list[Reaction] = []
    fails = sorted(failures, key=lambda f: f.time_ns)
    decodings = sorted({v.decoding for v in violations})
    attempt_start = start_ns
    prev_t: int | None = None
    for f in fails:
        if prev_t is not None and f.time_ns - prev_t > merge_ns:
            attempt_start = prev_t
        for p in decodings:
            cands = [v for v in violations if v.decoding == p and attempt_start <= v.start_ns <= f.time_ns]
            if cands:
                v = min(cands, key=lambda x: x.start_ns)
                out.append(Reaction(f, v, (f.time_ns - v.start_ns) / 1e9, p))
        prev_t = f.time_ns if prev_t is None or f.time_ns - prev_t > merge_ns else prev_t
    return out


__all__ = ["Reaction", "times_to_react"]
