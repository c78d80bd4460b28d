"""Context-aware safety analysis: segmentation, per-subtask constraints, violations, vision
failures, time to react, and the annotation of logs with the results.

Public API (batch audit)::

    model = learn(paths)                        # ContextModel; model.save("model.json")
    model = load_model("model.json")
    summary = annotate_log("in.mcap", "out.mcap", model)   # AnnotationSummary; summary.to_dict()
    risk = FailureRisk.load("eval_out/risk-all-m0.json")    # which violations predict a failure
    summary = annotate_log("in.mcap", "out.mcap", model, margin=0, risk=risk)
"""

from .annotate import AnnotationSummary, annotate_log
from .errors import ExecutionalErrorDetector, MinMaxErrorMonitor
from .model import ContextModel, learn, load_model
from .risk import FailureRisk, RiskAlarm

__all__ = ["AnnotationSummary", "ContextModel", "ExecutionalErrorDetector", "FailureRisk", "MinMaxErrorMonitor", "RiskAlarm",
           "annotate_log", "learn", "load_model"]
