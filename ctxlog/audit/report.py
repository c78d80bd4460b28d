"""The audit report: a static HTML page (PNG plots next to it, no scripts, no CDN), Markdown, CSV.

Everything is read from the index (the logs of the latest run), so the report of an interrupted
or a resumed audit is always complete for what is done.
"""

from __future__ import annotations

import csv
import datetime as dt
import functools
import html
import io
import json
import os
from pathlib import Path
from typing import Any

from ctxlog.log import Key

from .findings import (
    FAILURE_POINTS,
    NO_WARNING_POINTS,
    PREDICTED_POINTS,
    QUALITY_DEFAULT_POINTS,
    QUALITY_POINTS,
    TTR_REFERENCE_S,
    VIOLATION_CAP,
)
from .index import VIEWS, Index

DECODING = Key.DECODING  # the index's column (schema version 2; ``path`` before)

PLOTS = {
    "risk": "audit_risk.png",
    "violations": "audit_violations_by_subtask.png",
    "ttr": "audit_time_to_react.png",
    "failures": "audit_failures_over_archive.png",
}
BAND_COLOURS = {"high": "#c0392b", "medium": "#e67e22", "low": "#f1c40f", "none": "#27ae60",
                "unknown": "#7f8c8d"}
CSV_COLUMNS = ["rank", "log", "format", "status", "band", "risk", "n_failures", "n_violations",
               "min_ttr_s", "where", "n_quality", "quality_kinds", "duration_s", "error_class", "exit_code",
               "error", "annotated", "review", "findings_json", "input_hash"]


def _write_text(path: Path, text: str) -> Path:
    part = path.with_name(path.name + ".part")
    part.write_text(text, encoding="utf-8")
    os.replace(part, path)
    return path


def _own_errors(logs: list[dict[str, Any]]) -> None:
    """Give each copy of a de-duplicated log its own error text: a file with the same bytes as
    the one audited shows its own path, and says whose result it shares."""
    path_of = {lg["log"]: lg.get("path") for lg in logs if lg.get("log") == lg.get("source")}
    for lg in logs:
        if lg.get("status") != "error" or not lg.get("error") or lg.get("source") in (None, lg.get("log")):
            continue
        orig = path_of.get(lg["source"])
        err = lg["error"].replace(orig, lg["path"]) if orig and lg.get("path") else lg["error"]
        lg["error"] = f"{err} (same bytes as {lg['source']}, audited once)"


def _md(text: Any) -> str:
    """Text for a Markdown table cell or list item: no raw HTML, no cell breaks."""
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace("|", "\\|")


def collect(index: Index) -> dict[str, Any]:
    """Everything the report shows, from the index (latest run)."""
    run = next(index.rows("SELECT * FROM runs ORDER BY run_id DESC LIMIT 1"), {})
    logs = list(index.rows(
        "SELECT * FROM v_logs ORDER BY (status = 'error') DESC, risk DESC, log"))
    logs = [dict(lg) for lg in logs]
    _own_errors(logs)
    keys = {lg["key"] for lg in logs}
    per: dict[str, dict[str, list[dict[str, Any]]]] = {k: {"violations": [], "failures": [],
                                                          "ttr": [], "quality": [], "subtasks": []}
                                                      for k in keys}
    for table, name, order in (("violations", "violations", "count DESC"),
                               ("failures", "failures", "t_s"),
                               ("time_to_react", "ttr", "seconds"),
                               ("quality", "quality", "kind"),
                               ("subtasks", "subtasks", "subtask_id")):
        for r in index.rows(f"SELECT * FROM {table} ORDER BY {order}"):
            if r["key"] in per:
                per[r["key"]][name].append(r)
    by_subtask = list(index.rows("SELECT * FROM v_violations_by_subtask"))
    return {"run": run, "logs": logs, "per": per, "by_subtask": by_subtask}


# -- plots ---------------------------------------------------------------------------------------


def _plots(data: dict[str, Any], out: Path) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    files: dict[str, Path] = {}
    logs = [lg for lg in data["logs"] if lg["status"] == "done"]

    def save(fig: Any, name: str) -> Path:
        p = out / PLOTS[name]
        part = p.with_name(p.name + ".part")
        fig.savefig(part, format="png", dpi=100, bbox_inches="tight")
        plt.close(fig)
        os.replace(part, p)
        files[name] = p
        return p

    def empty(ax: Any, text: str) -> None:
        ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="#555")
        ax.set_xticks([])
        ax.set_yticks([])

    # 1. risk per log, ranked
    ranked = sorted(logs, key=lambda lg: -(lg["risk"] or 0))[:40]
    fig, ax = plt.subplots(figsize=(7, max(2.4, 0.26 * len(ranked) + 1.2)))
    if ranked:
        names = [lg["log"] for lg in ranked][::-1]
        vals = [lg["risk"] or 0 for lg in ranked][::-1]
        cols = [BAND_COLOURS.get(lg["band"] or "none", "#999") for lg in ranked][::-1]
        ax.barh(range(len(names)), vals, color=cols)
        ax.set_yticks(range(len(names)), [n if len(n) < 45 else "…" + n[-44:] for n in names],
                      fontsize=8)
        ax.set_xlabel("risk score")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.axvline(10, color=BAND_COLOURS["high"], ls="--", lw=0.8)
        ax.axvline(3, color=BAND_COLOURS["medium"], ls="--", lw=0.8)
    else:
        empty(ax, "no audited logs")
    ax.set_title("Risk per log (dashed: medium >= 3, high >= 10)")
    save(fig, "risk")

    # 2. violations per subtask, stacked by parameter
    rows = data["by_subtask"]
    n_sub = len({r["subtask"] for r in rows})
    fig, ax = plt.subplots(figsize=(7, max(2.4, 0.45 * n_sub + 1.4)))
    if rows:
        subtasks = sorted({r["subtask"] or "?" for r in rows})
        params = sorted({f"{r['arm']}/{r['parameter']}" if r["arm"] else r["parameter"]
                         for r in rows})
        left = [0.0] * len(subtasks)
        cmap = plt.get_cmap("tab10")
        for j, p in enumerate(params):
            vals = [sum(r["violations"] for r in rows if (r["subtask"] or "?") == s and
                        (f"{r['arm']}/{r['parameter']}" if r["arm"] else r["parameter"]) == p)
                    for s in subtasks]
            ax.barh(range(len(subtasks)), vals, left=left, label=p, color=cmap(j % 10))
            left = [a + b for a, b in zip(left, vals, strict=True)]
        ax.set_yticks(range(len(subtasks)), subtasks, fontsize=8)
        ax.set_xlabel("violation events (offline decoding)")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.legend(fontsize=7, loc="lower right", title="arm/parameter", title_fontsize=7)
    else:
        empty(ax, "no violations in the archive")
    ax.set_title("Violations per subtask")
    save(fig, "violations")

    # 3. time-to-react distribution
    fig, ax = plt.subplots(figsize=(7, 3.0))
    ttrs = [t["seconds"] for lg in logs for t in data["per"][lg["key"]]["ttr"]
            if t["seconds"] is not None and t[DECODING] != "causal"]
    if not ttrs:
        ttrs = [t["seconds"] for lg in logs for t in data["per"][lg["key"]]["ttr"]
                if t["seconds"] is not None]
    if ttrs:
        top = max(TTR_REFERENCE_S, max(ttrs)) * 1.05
        ax.hist(ttrs, bins=[top * i / 30 for i in range(31)], color="#2c7fb8", edgecolor="white")
        ax.axvline(TTR_REFERENCE_S, color=BAND_COLOURS["high"], ls="--", lw=1,
                   label=f"{TTR_REFERENCE_S:g} s reference")
        ax.set_xlim(0, max(TTR_REFERENCE_S, max(ttrs)) * 1.08)
        ax.set_xlabel("time from first violation to failure (s)")
        ax.set_ylabel("failures")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.legend(fontsize=8)
    else:
        empty(ax, "no failure was preceded by a violation")
    ax.set_title("Warning time before failures (time to react)")
    save(fig, "ttr")

    # 4. failures and violations over the archive (logs in recording order)
    chrono = sorted(logs, key=lambda lg: (lg["start_ns"] or 0, lg["log"]))
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 4.0), sharex=True)
    if chrono:
        x = range(len(chrono))
        a1.bar(x, [lg["n_failures"] or 0 for lg in chrono], color=BAND_COLOURS["high"])
        a1.set_ylabel("failures")
        a2.bar(x, [lg["n_violations"] or 0 for lg in chrono], color=BAND_COLOURS["medium"])
        a2.set_ylabel("violations")
        for a in (a1, a2):
            a.yaxis.set_major_locator(MaxNLocator(integer=True))
        if len(chrono) <= 40:
            a2.set_xticks(list(x), [lg["log"].rsplit("/", 1)[-1][:18] for lg in chrono],
                          rotation=60, ha="right", fontsize=7)
        else:
            a2.set_xlabel("logs in recording order")
    else:
        empty(a1, "no audited logs")
    a1.set_title("Failures and violations over the archive (recording order)")
    save(fig, "failures")
    return files


# -- HTML ----------------------------------------------------------------------------------------

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px;color:#222;max-width:1200px}
h1{font-size:22px;margin-bottom:4px} h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ddd}
h3{font-size:15px;margin:18px 0 6px} .meta{color:#555;font-size:13px}
table{border-collapse:collapse;font-size:13px;margin:6px 0} th,td{border:1px solid #ddd;padding:3px 7px}
th{background:#f4f4f4;text-align:left} td.n{text-align:right;font-variant-numeric:tabular-nums} td.o{white-space:nowrap}
.band{display:inline-block;padding:1px 8px;border-radius:9px;color:#fff;font-size:12px;font-weight:600}
.cards{display:flex;gap:12px;flex-wrap:wrap;margin:12px 0}
.card{border:1px solid #ddd;border-radius:6px;padding:8px 14px;min-width:110px}
.card b{display:block;font-size:22px} .err{color:#a00} code{background:#f4f4f4;padding:0 3px}
img{max-width:100%;border:1px solid #eee} .small{font-size:12px;color:#555}
.plots{display:grid;grid-template-columns:1fr 1fr;gap:12px;align-items:start}
"""


def _e(x: Any) -> str:
    return html.escape("" if x is None else str(x))


def _num(x: Any, nd: int = 2) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def _g(x: Any) -> str:
    return "–" if x is None else f"{float(x):.3g}"


def _band(b: str | None) -> str:
    b = b or "unknown"
    fg = "#222" if b == "low" else "#fff"
    return f'<span class="band" style="background:{BAND_COLOURS.get(b, "#999")};color:{fg}">{_e(b)}</span>'


def _rel(path: str | None, out: Path) -> str | None:
    if not path or not Path(path).exists():
        return None
    return Path(os.path.relpath(path, out)).as_posix()


def _links(lg: dict[str, Any], out: Path) -> str:
    parts = []
    for label, col in (("MCAP", "annotated"), (".rrd", "review"), ("JSON", "findings_json")):
        rel = _rel(lg.get(col), out)
        if rel:
            parts.append(f'<a href="{_e(rel)}">{label}</a>')
    return " · ".join(parts) or "–"


def where(p: dict[str, list[dict[str, Any]]]) -> str:
    """Where to look in a log: its first violation (arm, parameter, subtask, time) and its
    first failure (type, time), as plain text."""
    parts = []
    vio = [v for v in p["violations"] if v[DECODING] != "causal"] or p["violations"]
    if vio:
        v = min(vio, key=lambda v: v["first_s"] if v["first_s"] is not None else 1e18)
        more = len({(x["subtask"], x["parameter"], x["arm"]) for x in vio}) - 1
        parts.append(f"{v['arm']} {v['parameter']} {v['bound']} in '{v['subtask']}' at "
                     f"{v['first_s']:.2f} s" + (f" (+{more} more)" if more > 0 else ""))
    if p["failures"]:
        f = p["failures"][0]
        parts.append(f"{f['type']} at {f['t_s']:.2f} s")
    return "; ".join(parts)


def _warning(lg: dict[str, Any]) -> str:
    if lg["min_ttr_s"] is not None:
        return _num(lg["min_ttr_s"])
    return '<b class="err">none</b>' if (lg["n_failures"] or 0) > 0 else "–"


@functools.lru_cache(maxsize=256)
def _findings_doc(path: str | None) -> dict[str, Any]:
    """A log's findings.json (read once per report), {} when missing or unreadable."""
    try:
        doc = json.loads(Path(path).read_text()) if path else {}  # type: ignore[arg-type]
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _vision_note(lg: dict[str, Any]) -> str:
    """Whether failures could be looked for in the video (from findings.json)."""
    v = (_findings_doc(lg["findings_json"]).get("annotation") or {}).get("vision")
    if not isinstance(v, dict):
        return ""
    if v.get("ran"):
        return f' · vision: {_e(v.get("frames_analysed", "?"))} frames of {_e(v.get("camera", ""))} analysed'
    return f' · <b>vision not run</b>: {_e(v.get("reason", "no video"))} (failures cannot be seen)'


def _predicted(lg: dict[str, Any]) -> list[dict[str, Any]]:
    """The failure-risk model's predicted failures of a log (findings.json; audits with --risk)."""
    return list(_findings_doc(lg["findings_json"]).get("predicted") or [])


def _md_warning(lg: dict[str, Any]) -> str:
    if lg["min_ttr_s"] is not None:
        return _num(lg["min_ttr_s"])
    return "**none**" if (lg["n_failures"] or 0) > 0 else "–"


def _anchor(lg: dict[str, Any]) -> str:
    return "log-" + lg["key"][:12]


def _headline(data: dict[str, Any]) -> list[str]:
    logs = data["logs"]
    done = [lg for lg in logs if lg["status"] == "done"]
    fail = [lg for lg in done if (lg["n_failures"] or 0) > 0]
    vio = [lg for lg in done if (lg["n_violations"] or 0) > 0]
    errs = [lg for lg in logs if lg["status"] == "error"]
    lines = []
    if fail:
        ttr = [(lg["min_ttr_s"], lg["log"]) for lg in fail if lg["min_ttr_s"] is not None]
        s = f"{len(fail)} log(s) show a failure"
        if ttr:
            t, name = min(ttr)
            s += f"; the shortest warning before a failure was {t:.2f} s (<i>{_e(name)}</i>)"
        nowarn = [lg for lg in fail if lg["min_ttr_s"] is None]
        if nowarn:
            s += f"; {len(nowarn)} failure log(s) had no preceding violation (no warning)"
        lines.append(s + ".")
    if vio:
        lines.append(f"{len(vio)} log(s) show unsafe motion (violations of the learned "
                     f"per-subtask bounds), {sum(lg['n_violations'] or 0 for lg in vio)} events in all.")
    if not fail and not vio and done:
        lines.append("No log shows unsafe motion or a failure.")
    if errs:
        lines.append(f'<span class="err">{len(errs)} log(s) could not be audited</span> '
                     f'(see <a href="#errors">below</a>).')
    dq = [lg for lg in done if (lg["n_quality"] or 0) > 0]
    if dq:
        lines.append(f"{len(dq)} log(s) have data-quality problems that limit what they prove.")
    return lines


def render_html(data: dict[str, Any], out: Path, plots: dict[str, Path]) -> str:
    run, logs, per = data["run"], data["logs"], data["per"]
    done = [lg for lg in logs if lg["status"] == "done"]
    bands = {b: sum(1 for lg in done if lg["band"] == b) for b in ("high", "medium", "low", "none")}
    errs = [lg for lg in logs if lg["status"] == "error"]
    when = dt.datetime.fromtimestamp(run.get("started_at") or 0, tz=dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    h: list[str] = ['<!DOCTYPE html>', '<html lang="en"><head><meta charset="utf-8">',
                    f'<title>ctxlog audit: {_e(Path(run.get("archive") or "").name)}</title>',
                    f'<style>{_CSS}</style></head><body>',
                    f'<h1>Audit of {_e(run.get("archive"))}</h1>',
                    f'<p class="meta">{when} · model <code>{_e(Path(run.get("model_path") or "").name)}</code> '
                    f'(sha256 {_e((run.get("model_hash") or "")[:12])}) · ctxlog {_e(run.get("ctxlog_version"))} · '
                    f'options <code>{_e(run.get("options"))}</code> · this run: '
                    f'{_e(run.get("n_processed"))} audited, {_e(run.get("n_skipped"))} unchanged '
                    f'(from the index), {_e(_num(run.get("wall_s"), 1))} s</p>']
    h.append('<div class="cards">')
    for label, val, col in (("logs", len(logs), "#222"), ("high risk", bands["high"], BAND_COLOURS["high"]),
                            ("medium", bands["medium"], BAND_COLOURS["medium"]),
                            ("low", bands["low"], "#b7950b"), ("clean", bands["none"], BAND_COLOURS["none"]),
                            ("not audited", len(errs), BAND_COLOURS["unknown"])):
        h.append(f'<div class="card"><b style="color:{col}">{val}</b>{label}</div>')
    h.append('</div>')
    h.append("<ul>" + "".join(f"<li>{x}</li>" for x in _headline(data)) + "</ul>")

    h.append('<h2 id="ranking">Logs ranked by risk</h2>')
    h.append('<table><tr><th>#</th><th>log</th><th>risk</th><th></th><th>failures</th><th>violations</th>'
             '<th>shortest warning (s)</th><th>where (first violation; first failure, s from log start)'
             '</th><th>data quality</th><th>outputs (annotated MCAP, Rerun review, findings)</th></tr>')
    for i, lg in enumerate(logs, 1):
        q = per[lg["key"]]["quality"]
        kinds = sorted({x["kind"] for x in q})
        if lg["status"] == "error":
            h.append(f'<tr><td class="n">{i}</td><td><a href="#{_anchor(lg)}">{_e(lg["log"])}</a></td>'
                     f'<td class="n">–</td><td>{_band("unknown")}</td>'
                     f'<td colspan="5" class="err">not audited: {_e(lg["error_class"])} '
                     f'(exit code {_e(lg["exit_code"])})</td><td>–</td></tr>')
            continue
        h.append(f'<tr><td class="n">{i}</td><td><a href="#{_anchor(lg)}">{_e(lg["log"])}</a></td>'
                 f'<td class="n">{_num(lg["risk"], 1)}</td><td>{_band(lg["band"])}</td>'
                 f'<td class="n">{_num(lg["n_failures"])}</td><td class="n">{_num(lg["n_violations"])}</td>'
                 f'<td class="n">{_warning(lg)}</td><td class="small">{_e(where(per[lg["key"]])) or "–"}</td>'
                 f'<td>{_e(", ".join(kinds)) or "ok"}</td><td class="o">{_links(lg, out)}</td></tr>')
    h.append('</table>')

    h.append('<h2 id="plots">Plots</h2><div class="plots">')
    for name in ("risk", "violations", "ttr", "failures"):
        if name in plots:
            h.append(f'<div><img src="{_e(plots[name].name)}" alt="{_e(name)} plot"></div>')
    h.append('</div>')

    if errs:
        h.append('<h2 id="errors">Logs that could not be audited</h2>')
        h.append('<table><tr><th>log</th><th>format</th><th>class</th><th>exit code</th><th>error</th>'
                 '<th>attempts</th></tr>')
        for lg in errs:
            h.append(f'<tr id="{_anchor(lg)}"><td>{_e(lg["log"])}</td><td>{_e(lg["format"])}</td>'
                     f'<td>{_e(lg["error_class"])}</td><td class="n">{_e(lg["exit_code"])}</td>'
                     f'<td class="err">{_e(lg["error"])}</td><td class="n">{_e(lg["attempts"])}</td></tr>')
        h.append('</table>')
        h.append('<p class="small">A truncated MCAP can be salvaged with <code>ctxlog recover</code>, '
                 'or audited with <code>ctxlog audit ... --recover</code>. Errors of class '
                 '<code>internal</code> or <code>crash</code> are retried on the next run; others '
                 'only with <code>--retry-errors</code>.</p>')

    h.append('<h2 id="details">Per-log findings</h2>')
    predicted = {lg["key"]: _predicted(lg) for lg in done}
    clean = [lg for lg in done if not (per[lg["key"]]["failures"] or per[lg["key"]]["violations"]
                                       or per[lg["key"]]["quality"] or predicted[lg["key"]])]
    for lg in done:
        if lg in clean:
            continue
        p = per[lg["key"]]
        h.append(f'<h3 id="{_anchor(lg)}">{_e(lg["log"])} {_band(lg["band"])} '
                 f'<span class="small">risk {_num(lg["risk"], 1)} · {_num(lg["duration_s"], 1)} s · '
                 f'{_e(lg["format"])} · {_links(lg, out)}</span></h3>')
        subs = ", ".join(f'{_e(s["subtask"])} ×{s["count"]}' for s in p["subtasks"]) or "none found"
        h.append(f'<p class="small">Subtasks found: {subs}{_vision_note(lg)}</p>')
        if predicted[lg["key"]]:
            h.append('<table><tr><th>predicted failure at (s)</th><th>failure</th><th>rule (risk model)</th>'
                     '<th>subtask</th></tr>' + "".join(
                         f'<tr><td class="n">{_num(a.get("t_s"))}</td><td>{_e(a.get("failure", ""))}</td>'
                         f'<td>{_e(a.get("rule", ""))}</td><td>{_e(a.get("subtask", ""))}</td></tr>'
                         for a in predicted[lg["key"]]) + '</table>')
        if p["failures"]:
            h.append('<table><tr><th>failure at (s)</th><th>type</th><th>method</th><th>confidence</th>'
                     '</tr>' + "".join(
                         f'<tr><td class="n">{_num(f["t_s"])}</td><td>{_e(f["type"])}</td>'
                         f'<td>{_e(f["method"])}</td><td class="n">{_num(f["confidence"])}</td></tr>'
                         for f in p["failures"]) + '</table>')
        if p["ttr"]:
            h.append('<table><tr><th>warning (s)</th><th>first violation at (s)</th><th>failure at (s)</th>'
                     '<th>failure</th><th>parameter</th><th>decoding</th></tr>' + "".join(
                         f'<tr><td class="n">{_num(t["seconds"])}</td><td class="n">{_num(t["violation_s"])}</td>'
                         f'<td class="n">{_num(t["t_s"])}</td><td>{_e(t["failure_type"])}</td>'
                         f'<td>{_e(t["parameter"])}</td><td>{_e(t[DECODING])}</td></tr>'
                         for t in p["ttr"]) + '</table>')
        vio = [v for v in p["violations"] if v[DECODING] != "causal"] or p["violations"]
        if vio:
            h.append('<table><tr><th>subtask</th><th>arm</th><th>parameter</th><th>bound</th><th>events</th>'
                     '<th>first at (s)</th><th>worst excess</th><th>decoding</th></tr>' + "".join(
                         f'<tr><td>{_e(v["subtask"])}</td><td>{_e(v["arm"])}</td><td>{_e(v["parameter"])}</td>'
                         f'<td>{_e(v["bound"])}</td><td class="n">{v["count"]}</td>'
                         f'<td class="n">{_num(v["first_s"])}</td>'
                         f'<td class="n">{_g(v["worst_excess"])} {_e(v["unit"])}</td>'
                         f'<td>{_e(v[DECODING])}</td></tr>' for v in vio) + '</table>')
        if p["quality"]:
            h.append('<ul class="small">' + "".join(
                f'<li><b>{_e(q["kind"])}</b> {_e(q["topic"])}: {_e(q["detail"])}</li>'
                for q in p["quality"]) + '</ul>')
    if clean:
        h.append('<h3 id="clean">No violations, no failures, no data-quality problems '
                 f'({len(clean)} logs)</h3><table><tr><th>log</th><th>duration (s)</th>'
                 '<th>subtasks found</th><th>outputs</th></tr>')
        for lg in clean:
            subs = ", ".join(_e(s["subtask"]) for s in per[lg["key"]]["subtasks"]) or "none"
            h.append(f'<tr id="{_anchor(lg)}"><td>{_e(lg["log"])}</td>'
                     f'<td class="n">{_num(lg["duration_s"], 1)}</td><td class="small">{subs}'
                     f'{_vision_note(lg)}</td><td>{_links(lg, out)}</td></tr>')
        h.append('</table>')

    qp = ", ".join(f"{k} {v:g}" for k, v in QUALITY_POINTS.items())
    h.append('<h2 id="method">How the risk score is computed</h2>')
    h.append(f'<p class="small">risk = {FAILURE_POINTS:g} × failures + min({VIOLATION_CAP:g}, violation events) '
             f'+ per failure: {NO_WARNING_POINTS:g} if no violation preceded it, else '
             f'{NO_WARNING_POINTS:g} × max(0, 1 − warning / {TTR_REFERENCE_S:g} s) '
             f'+ per data-quality problem: {QUALITY_DEFAULT_POINTS:g} ({qp}) '
             f'+ per failure predicted by the risk model (audits with --risk): {PREDICTED_POINTS:g}. '
             f'Bands: high ≥ 10 (every log with a failure), medium ≥ 3, low &gt; 0, clean = 0.</p>')
    h.append('<p class="small">The index <code>audit.sqlite</code> next to this page holds every finding. '
             'Views: ' + ", ".join(f"<code>{_e(k)}</code> ({_e(v)})" for k, v in VIEWS.items()) +
             '. Run one with <code>ctxlog audit --out DIR --query v_risky_logs</code>.</p>')
    h.append('</body></html>')
    return "\n".join(h)


# -- Markdown and CSV ----------------------------------------------------------------------------


def render_markdown(data: dict[str, Any], out: Path) -> str:
    run, logs, per = data["run"], data["logs"], data["per"]
    m = [f"# Audit of {run.get('archive')}", "",
         f"model `{Path(run.get('model_path') or '').name}` (sha256 {(run.get('model_hash') or '')[:12]}), "
         f"ctxlog {run.get('ctxlog_version')}, {run.get('n_processed')} audited, "
         f"{run.get('n_skipped')} unchanged.", ""]
    m += [f"- {x}".replace("<i>", "*").replace("</i>", "*") for x in _headline(data)
          if "<span" not in x]
    errs = [lg for lg in logs if lg["status"] == "error"]
    if errs:
        m.append(f"- {len(errs)} log(s) could not be audited (see below).")
    m += ["", "| # | log | risk | band | failures | violations | shortest warning (s) | where | data quality | annotated |",
          "|---:|---|---:|---|---:|---:|---:|---|---|---|"]
    for i, lg in enumerate(logs, 1):
        kinds = ", ".join(sorted({q["kind"] for q in per[lg["key"]]["quality"]})) or "ok"
        if lg["status"] == "error":
            m.append(f"| {i} | {_md(lg['log'])} | – | unknown | – | – | – | – | not audited: {lg['error_class']} | – |")
            continue
        rel = _rel(lg.get("annotated"), out)
        m.append(f"| {i} | {_md(lg['log'])} | {_num(lg['risk'], 1)} | {lg['band']} | {_num(lg['n_failures'])} | "
                 f"{_num(lg['n_violations'])} | {_md_warning(lg)} | {where(per[lg['key']]) or '–'} | {kinds} | "
                 f"{f'[mcap]({rel})' if rel else '–'} |")
    if errs:
        m += ["", "## Logs that could not be audited", ""]
        m += [f"- **{_md(lg['log'])}** ({lg['error_class']}, exit code {lg['exit_code']}): {_md(lg['error'])}"
              for lg in errs]
    m += ["", "## Plots", ""] + [f"![{k}]({v})" for k, v in PLOTS.items()]
    return "\n".join(m) + "\n"


def render_csv(data: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for i, lg in enumerate(data["logs"], 1):
        kinds = ";".join(sorted({q["kind"] for q in data["per"][lg["key"]]["quality"]}))
        w.writerow({**lg, "rank": i, "quality_kinds": kinds, "where": where(data["per"][lg["key"]])})
    return buf.getvalue()


def _plot_signature(data: dict[str, Any]) -> str:
    import hashlib

    cols = ("log", "status", "band", "risk", "n_failures", "n_violations", "start_ns")
    sig = {"logs": [[lg[c] for c in cols] for lg in data["logs"]],
           "by_subtask": data["by_subtask"],
           "ttr": [[t["seconds"], t[DECODING]] for p in data["per"].values() for t in p["ttr"]],
           "plots": PLOTS}
    return hashlib.sha256(json.dumps(sig, sort_keys=True, default=str).encode()).hexdigest()


def _cached_plots(sig: str, out: Path) -> dict[str, Path] | None:
    """The plots of the last report when what they show has not changed (a re-run with nothing
    new then spends no time in matplotlib); None when they must be drawn."""
    marker = out / ".plots.sha256"
    files = {k: out / v for k, v in PLOTS.items()}
    if marker.exists() and marker.read_text() == sig and all(f.exists() for f in files.values()):
        return files
    return None


def write_report(index: Index, out: str | os.PathLike[str]) -> dict[str, Path]:
    """Write report.html, report.md, report.csv and the audit_*.png plots into ``out``."""
    out = Path(out)
    _findings_doc.cache_clear()  # findings.json files may have been rewritten since the last report
    data = collect(index)
    sig = _plot_signature(data)
    files = _cached_plots(sig, out)
    if files is None:
        files = dict(_plots(data, out))
        _write_text(out / ".plots.sha256", sig)  # only once every plot is in place
    files["html"] = _write_text(out / "report.html", render_html(data, out, files))
    files["md"] = _write_text(out / "report.md", render_markdown(data, out))
    files["csv"] = _write_text(out / "report.csv", render_csv(data))
    return files
