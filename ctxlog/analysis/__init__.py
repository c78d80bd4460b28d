"""Context-aware safety analysis: segmentation, per-subtask constraints, violations, vision
failures, time to react, and the annotation of logs with the results.

Public API (batch audit)::

    model = learn(paths)                        # ContextModel; model.save("model.json")
    model = load_model("model.json")
    summary = annotate_log("in.mcap", "out.mcap", model)   # AnnotationSummary; summary.to_dict()
"""

from .annotate import AnnotationSummary, annotate_log
from .model import ContextModel, learn, load_model

__all__ = ["AnnotationSummary", "ContextModel", "annotate_log", "learn", "load_model"]
