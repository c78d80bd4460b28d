"""Viewers of canonical ctxlog logs: the Rerun post-operative review (``export_review``)."""

from .blueprint import FRAME_TIMELINE, TIMELINE, Layout, build_blueprint
from .review import BoundSpec, ReviewSummary, bound_steps, export_review, flag_steps, parse_bounds

__all__ = [
    "FRAME_TIMELINE",
    "TIMELINE",
    "BoundSpec",
    "Layout",
    "ReviewSummary",
    "bound_steps",
    "build_blueprint",
    "export_review",
    "flag_steps",
    "parse_bounds",
]
