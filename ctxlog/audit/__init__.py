"""Batch audit of a log archive: which logs show unsafe motion, where, and how much warning.

``ctxlog audit ARCHIVE --model M --out DIR`` finds every recording (``discover``), converts and
annotates each one in worker processes or on a Dask cluster (``runner``), keeps a resumable SQLite
index keyed by content hash (``index``), reads the findings back from the annotated logs
(``findings``) and writes a ranked HTML / Markdown / CSV report with plots (``report``).
"""

from .discover import MARKER, Source, content_hash, discover
from .findings import Findings, band, read_findings
from .index import VIEWS, Index
from .report import write_report
from .runner import (
    Audit,
    AuditOptions,
    AuditSummary,
    AuditTask,
    Plan,
    process_log,
    result_key,
    run_audit,
    run_tasks,
    with_stages,
)

__all__ = [
    "MARKER",
    "VIEWS",
    "Audit",
    "AuditOptions",
    "AuditSummary",
    "AuditTask",
    "Findings",
    "Index",
    "Plan",
    "Source",
    "band",
    "content_hash",
    "discover",
    "process_log",
    "read_findings",
    "result_key",
    "run_audit",
    "run_tasks",
    "with_stages",
    "write_report",
]
