"""The names of a canonical ctxlog log, defined once: topics, analysis channels, attachments,
metadata records, metadata keys (with their former names, read as a fallback) and log sources.

Every layer (converters, analysis, viewers, evaluate, audit, live) imports its names from here
rather than spelling them, so a channel that annotate writes is the channel review and audit read.
docs/log-format.md documents each one with its schema and units. Names are plain strings, so other
topics stay legal in a log.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, ClassVar


class Topic:
    """Source topics: what converters and the simulator write."""

    KIN_LEFT = "/kinematics/left"  # patient-side left arm (Raven gold arm, JIGSAWS slave left)
    KIN_RIGHT = "/kinematics/right"
    KIN_MASTER_LEFT = "/kinematics/master_left"  # JIGSAWS master tool manipulators
    KIN_MASTER_RIGHT = "/kinematics/master_right"
    CAMERA_PREFIX = "/camera/"  # /camera/<name>: foxglove.CompressedImage (JPEG)
    LABEL_PREFIX = "/labels/"  # ground truth from the source: /labels/subtask, /labels/gesture, ...
    LABEL_SUBTASK = "/labels/subtask"
    LABEL_GESTURE = "/labels/gesture"
    # executional-error ground truth per labelled gesture clip: 0 error-free, 1 erroneous, -1 unlabelled
    LABEL_ERROR = "/labels/error"
    LABEL_ERROR_CLIPS = "/labels/error_clips"  # foxglove.Event per clip: gesture, error, error_types
    TRUTH_EVENTS = "/truth/events"  # simulator / fault-injection ground truth (foxglove.Event)
    TRUTH_FAULT = "/truth/fault"  # injected fault window (foxglove.Event)
    ANALYSIS_PREFIX = "/ctxlog/"  # reserved for analysis results: see :class:`Analysis`

    @staticmethod
    def kinematics(arm: str) -> str:
        return f"/kinematics/{arm}"

    @staticmethod
    def camera(name: str) -> str:
        return f"/camera/{name}"

    @staticmethod
    def label(kind: str) -> str:
        return f"/labels/{kind}"


class Analysis:
    """The ``/ctxlog/`` channels that ``annotate`` (and the live recorder) write."""

    PREFIX = Topic.ANALYSIS_PREFIX
    SUBTASK = "/ctxlog/subtask"  # ctxlog.Label: offline (Viterbi) context
    SUBTASK_CAUSAL = "/ctxlog/subtask_causal"  # ctxlog.Label: causal (forward-only) context
    SUBTASK_SPANS = "/ctxlog/subtask_spans"  # foxglove.Event per segment of each decoding (key decoding)
    VIOLATIONS = "/ctxlog/violations"  # foxglove.Event per constraint violation
    VIOLATION_LOG = "/ctxlog/violation_log"  # foxglove.Log, one line per violation
    RISK_ALARMS = "/ctxlog/risk_alarms"  # foxglove.Event: the risk-graded monitor's alarm
    RISK_LOG = "/ctxlog/risk_log"  # foxglove.Log
    ERROR_PROBABILITY = "/ctxlog/error_probability"  # ctxlog.Scalar in [0, 1], offline context
    ERROR_PROBABILITY_CAUSAL = "/ctxlog/error_probability_causal"
    PREDICTED_ERROR = "/ctxlog/predicted_error"  # ctxlog.Scalar, 0 or 1
    PREDICTED_ERROR_CAUSAL = "/ctxlog/predicted_error_causal"
    ERROR_EVENTS = "/ctxlog/error_events"  # foxglove.Event per gesture predicted erroneous
    FAILURES = "/ctxlog/failures"  # foxglove.Event per failure detected from video
    FAILURE_LOG = "/ctxlog/failure_log"  # foxglove.Log
    TIME_TO_REACT = "/ctxlog/time_to_react"  # foxglove.Event: violation onset -> failure, s
    SSIM_PREFIX = "/ctxlog/ssim/"  # /ctxlog/ssim/<camera>: ctxlog.Scalar, SSIM with the previous frame
    PLOT_PREFIX = "/ctxlog/plot/"  # kinematics as plottable scalars (viewers)
    ALERTS = "/ctxlog/alerts"  # live monitor: foxglove.Log
    ALERT_EVENTS = "/ctxlog/alert_events"  # live monitor: JSON events

    DECODINGS = ("offline", "causal")  # offline: whole-log Viterbi; causal: what was known at t

    @staticmethod
    def ssim(camera: str) -> str:
        return f"{Analysis.SSIM_PREFIX}{camera}"

    @staticmethod
    def subtask(decoding: str) -> str:
        """The context channel of one decoding (``"offline"`` or ``"causal"``)."""
        return Analysis.SUBTASK_CAUSAL if decoding == "causal" else Analysis.SUBTASK

    @staticmethod
    def error_probability(decoding: str) -> str:
        return Analysis.ERROR_PROBABILITY_CAUSAL if decoding == "causal" else Analysis.ERROR_PROBABILITY

    @staticmethod
    def predicted_error(decoding: str) -> str:
        return Analysis.PREDICTED_ERROR_CAUSAL if decoding == "causal" else Analysis.PREDICTED_ERROR


class Attachment:
    """MCAP attachments ``annotate`` adds (JSON)."""

    BOUNDS = "ctxlog.bounds.json"  # the per-subtask bounds used, SI units
    MODEL = "ctxlog.model.json"  # the model file the log was annotated with


class Meta:
    """MCAP metadata record names."""

    PROVENANCE = "ctxlog.provenance"  # source files, converter, subject, trial
    REPAIRS = "ctxlog.repairs"  # what a converter repaired in its source
    DAMAGE = "ctxlog.damage"  # chunks `recover` left out of a damaged source
    ANNOTATION = "ctxlog.annotation"  # annotate's settings and summary
    CUT = "ctxlog.cut"  # the window `cut` kept
    FAULT = "ctxlog.fault"  # the fault `inject` placed


class Key:
    """Keys of the key/value metadata on ``/ctxlog/`` channels and events, and of the JSON that
    carries the same facts (annotate summaries, audit findings, campaign results, risk files)."""

    # which decoding of the context a result comes from: "offline" (whole-log Viterbi), "causal"
    # (forward filter: what a live monitor sees), see Analysis.DECODINGS
    DECODING = "decoding"
    DECODINGS = "decodings"  # ctxlog.annotation: JSON list of the decodings annotated
    CAUSAL_DECODING = "causal_decoding"  # ctxlog.annotation: how the causal context was decoded
    # their former names, in what ctxlog wrote before the rename (logs annotated, audit findings,
    # campaign results, risk files): read as a fallback, never written
    FORMER: ClassVar[Mapping[str, str]] = MappingProxyType(
        {DECODING: "path", DECODINGS: "paths", CAUSAL_DECODING: "causal_path"})


def decoding_of(values: Mapping[str, Any], default: Any = "offline") -> Any:
    """The decoding a metadata map or JSON object names (``Key.DECODING``), falling back to its
    former key ``path`` (logs annotated, files written before the rename), else ``default``."""
    if Key.DECODING in values:
        return values[Key.DECODING]
    return values.get(Key.FORMER[Key.DECODING], default)


def with_decoding(values: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``values`` with the former keys (``path``, ``paths``, ``causal_path``) renamed to
    the current ones (a current key, when both are there, wins)."""
    out = dict(values)
    for key, former in Key.FORMER.items():
        if former in out:
            v = out.pop(former)
            out.setdefault(key, v)
    return out


class LogSource:
    """The ``name`` field of the foxglove.Log lines ctxlog writes."""

    VIOLATIONS = "ctxlog.violations"
    RISK = "ctxlog.risk"
    VISION = "ctxlog.vision"


# What annotate adds besides /ctxlog/ channels; re-annotating a log replaces these.
ANNOTATION_RECORDS = frozenset({Attachment.BOUNDS, Attachment.MODEL, Meta.ANNOTATION})
