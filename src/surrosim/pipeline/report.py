"""The study's metrics file (``metrics.json``, one section per stage) and its self-contained HTML report.

Sections: ``analysis`` (DSM and decomposition), ``refinement`` (paper Table 3 rows),
``validation`` (:func:`~surrosim.pipeline.validate.validate_study`) and ``bench``
(:func:`~surrosim.pipeline.bench.bench_study`).  The report shows whatever the study
holds and lists the rest as "not run"; figures are embedded as base64 PNG, so the one file
can be mailed or archived alone.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .._jsonio import read_json, write_json
from .._jsonio import to_json_data as jsonable
from .._lock import writes_study
from .._safeio import atomic_write_text
from ..errors import ValidationError
from ..vehicle.model import PAPER_OUTPUTS

__all__ = ["write_report", "write_metrics_section", "read_metrics", "jsonable", "METRICS_FILE", "REPORT_FILE", "SECTIONS"]

#: The study's metrics file: one JSON object, a key per section.
METRICS_FILE = "metrics.json"
#: The report's file name inside the study.
REPORT_FILE = "report.html"
#: Sections the report knows, in its order.
SECTIONS = ("analysis", "refinement", "validation", "bench")
_TIMING_FIGURE = "timing.png"


def read_metrics(study_dir: str | Path) -> dict[str, Any]:
    """The study's ``metrics.json`` as a dict (empty if the file does not exist).

    Raises
    ------
    ValidationError
        If the file exists but is not a JSON object.
    """
    path = Path(study_dir) / METRICS_FILE
    if not path.is_file():
        return {}
    doc = read_json(path, "read_metrics: metrics file")
    if not isinstance(doc, dict):
        raise ValidationError(f"read_metrics: {str(path)!r} holds a {type(doc).__name__}, expected a JSON object.")
    return doc


def write_metrics_section(study_dir: str | Path, section: str, data: Any) -> Path:
    """Set one section of ``study_dir/metrics.json`` (other sections kept), atomically; return its path.

    Non-finite floats are stored as null.  Read-modify-write: two processes writing sections
    of one study at the same moment can lose one of them; run the stages one after another.
    """
    if not isinstance(section, str) or not section:
        raise ValidationError(f"write_metrics_section: section = {section!r}, expected a non-empty name such as 'bench'.")
    root = Path(study_dir)
    doc = read_metrics(root)
    doc[section] = jsonable(data)
    return write_json(root / METRICS_FILE, doc)


# ------------------------------------------------------------------------------ pieces
def _e(x: Any) -> str:
    return html.escape(str(x))


def _num(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        return format(v, fmt) if math.isfinite(v) else "inf"
    return _e(v)


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]], bad: Sequence[bool] | None = None) -> str:
    out = ["<table><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for i, r in enumerate(rows):
        cls = ' class="bad"' if bad is not None and bad[i] else ""
        out.append(f"<tr{cls}>" + "".join(f"<td>{c if isinstance(c, _Raw) else _num(c)}</td>" for c in r) + "</tr>")
    return "\n".join(out) + "</table>"


class _Raw(str):
    """Already-escaped HTML for a table cell."""


def _img(path: Path, caption: str = "") -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    cap = _e(caption or path.name)
    return f'<figure><img alt="{cap}" src="data:image/png;base64,{data}"><figcaption>{cap}</figcaption></figure>'


def _not_run(what: str, how: str) -> str:
    return f'<p class="missing">not run: {_e(what)} (run <code>{_e(how)}</code>).</p>'


# ----------------------------------------------------------------------------- sections
def _analysis(doc: Mapping[str, Any] | None, figures: Sequence[Path]) -> str:
    parts = ["<h2>System analysis and decomposition (DSM)</h2>"]
    if doc:
        parts.append(f"<p>Cascade order: {_e(' → '.join(doc.get('order', [])))}; feedback marks "
                     f"{_num(doc.get('feedback_marks_original'))} originally, {_num(doc.get('feedback_marks'))} ordered, "
                     f"{_num(doc.get('feedback_marks_after_tearing'))} after tearing.</p>")
        subs = doc.get("submodels") or []
        if subs:
            parts.append(_table(["submodel", "members", "outputs"],
                                [(s.get("name"), ", ".join(s.get("members", [])), ", ".join(s.get("outputs", [])))
                                 for s in subs]))
        torn = doc.get("torn") or []
        if torn:
            parts.append(_table(["torn coupling", "port", "lag mean |PRE| %", "lag max |PRE| %"],
                                [(f"{t.get('provider')} → {t.get('consumer')}", t.get("port"), t.get("lag_mean_pre"),
                                  t.get("lag_max_pre")) for t in torn]))
    parts += [_img(p) for p in figures]
    if not doc and not figures:
        parts.append(_not_run("analysis", "surrosim analyze --figures STUDY/figures"))
    return "\n".join(parts)


def _pre_of(row: Mapping[str, Any], output: str) -> tuple[Any, Any]:
    pre = row.get("pre")
    if isinstance(pre, Mapping) and isinstance(pre.get(output), Mapping):
        p = pre[output]
        return p.get("mean_abs_pre", p.get("mean")), p.get("max_abs_pre", p.get("max"))
    if isinstance(pre, list):
        for p in pre:
            if isinstance(p, Mapping) and p.get("output") == output:
                return p.get("mean_abs_pre", p.get("mean")), p.get("max_abs_pre", p.get("max"))
    return row.get(f"{output}_mean_abs_pre", row.get(f"{output}_mean")), row.get(f"{output}_max_abs_pre", row.get(f"{output}_max"))


def _refinement(doc: Any) -> str:
    parts = ["<h2>Refinement (Table 3): cost and accuracy per round</h2>"]
    rows = doc.get("rows") if isinstance(doc, Mapping) else doc
    if not rows:
        return "\n".join(parts + [_not_run("refinement", "the refinement stage")])
    head = ["round", "action", "surrogates", "step µs", "step p99 µs"] + [f"{o} mean/max |PRE| %" for o in PAPER_OUTPUTS]
    body = []
    for r in rows:
        cells = [r.get("round"), r.get("action", "—"), r.get("n_surrogates"), r.get("step_us"), r.get("step_p99_us")]
        for o in PAPER_OUTPUTS:
            mean, mx = _pre_of(r, o)
            cells.append(_Raw(f"{_num(mean)} / {_num(mx)}"))
        body.append(cells)
    parts.append(_table(head, body))
    if isinstance(doc, Mapping) and ("accepted" in doc or doc.get("stopped")):
        parts.append(f"<p>Accepted: {_num(doc.get('accepted'))}; stopped: {_e(doc.get('stopped') or '—')}; "
                     f"refinement set: {_e(', '.join(doc.get('scenarios') or []) or '—')}.</p>")
    return "\n".join(parts)


def _validation(doc: Mapping[str, Any] | None, figures: Sequence[Path]) -> str:
    parts = ["<h2>Validation: GSBM against the reference, free run</h2>"]
    if not doc:
        return "\n".join(parts + [_not_run("validation", "surrosim validate STUDY")])
    a, dt = doc.get("acceptance", {}), doc.get("dt", {})
    parts.append(f"<p>GSBM step {_num(1e3 * dt.get('gsbm', math.nan))} ms, reference step "
                 f"{_num(1e3 * dt.get('reference', math.nan))} ms; PRE (eq. 1) on the GSBM's grid; accepted if "
                 f"max |PRE| ≤ {_num(a.get('max_abs_pre'))} % and mean |PRE| ≤ {_num(a.get('mean_abs_pre'))} %. "
                 f"All accepted: <b>{_num(doc.get('accepted'))}</b>.</p>")
    outputs = doc.get("outputs", list(PAPER_OUTPUTS))
    body, bad = [], []
    for name, e in doc.get("scenarios", {}).items():
        for mode, m in e.get("modes", {}).items():
            by = {p["output"]: p for p in m.get("outputs", [])}
            body.append([name, mode] + [_Raw(f"{_num(by.get(o, {}).get('mean_abs_pre'))} / "
                                             f"{_num(by.get(o, {}).get('max_abs_pre'))}") for o in outputs]
                        + [m.get("accepted")])
            bad.append(not m.get("accepted"))
    parts.append(_table(["scenario", "road"] + [f"{o} mean/max %" for o in outputs] + ["accepted"], body, bad))
    lc = doc.get("lane_change")
    if lc:
        parts.append(f"<h3>Closed loop: {_e(lc.get('scenario', 'lane change'))}</h3>")
        parts.append(_table(["model", "dt s", "max |path deviation| m", "RMS deviation m", "max |steering| deg"],
                            [(k, v.get("dt"), v.get("max_abs_deviation"), v.get("rms_deviation"),
                              v.get("max_abs_steering_deg")) if "failed" not in v else (k, _Raw(f"failed: {_e(v['failed'])}"))
                             for k, v in lc.get("models", {}).items()]))
        if "path_difference" in lc:
            d = lc["path_difference"]
            parts.append(f"<p>GSBM path − reference path at equal x: max {_num(d.get('max_abs'))} m, "
                         f"RMS {_num(d.get('rms'))} m.</p>")
    fr = doc.get("free_run")
    if fr:
        parts.append(f"<h3>Free run: {_num(fr.get('duration'))} s on {_e(fr.get('scenario'))}</h3>")
        for mode, m in fr.get("modes", {}).items():
            rows = [(c, p.get("min"), p.get("max"), p.get("max_abs"),
                     _Raw("—" if p.get("bound") is None else f"[{_num(p['bound'][0])}, {_num(p['bound'][1])}]"),
                     p.get("within")) for c, p in m.get("outputs", {}).items()]
            parts.append(f"<p>road {_e(mode)}: {'bounded and finite' if m.get('bounded') else '<b>NOT bounded</b>'}; "
                         f"worst max |PRE| {_num(m.get('pre', {}).get('worst_max_abs_pre'))} %.</p>")
            parts.append(_table(["output", "min", "max", "max |value|", "bound", "within"], rows,
                                [not r[-1] for r in rows]))
    rest = doc.get("resting")
    if rest:
        parts.append(f"<h3>Resting state: {rest.get('starts')} starts around cruising at {_num(rest.get('speed'))} m/s, "
                     f"inputs held {_num(rest.get('seconds'))} s</h3>")
        parts.append(f"<p>{'every judged output returned' if rest.get('passed') else '<b>did NOT return to rest</b>'} "
                     f"(tolerance: a quarter of each output's PRE floor).</p>")
        rows = [(o["output"], o.get("reference"), o.get("worst_end"), o.get("worst_deviation"), o.get("tolerance"),
                 o.get("returned")) for o in rest.get("outputs", [])]
        parts.append(_table(["output", "reference rest", "worst end", "|deviation|", "tolerance", "returned"], rows,
                            [not r[-1] for r in rows]))
    parts += [_img(p) for p in figures]
    return "\n".join(parts)


def _bench(doc: Mapping[str, Any] | None, figure: Path | None) -> str:
    parts = ["<h2>Timing study (paper 5.7, Figure 21)</h2>"]
    if not doc:
        return "\n".join(parts + [_not_run("bench", "surrosim bench STUDY")])
    parts.append(f"<p>{_e(doc.get('units', {}).get('note', ''))}</p>")
    rows = []
    for r in doc.get("scenarios", []):
        ref, g, comp = r.get("reference", {}), r.get("gsbm", {}), r.get("competitor") or {}
        rows.append((r.get("scenario"), ref.get("median_us"), ref.get("p99_us"), g.get("median_us"), g.get("p99_us"),
                     (r.get("gsbm_core") or {}).get("median_us"), g.get("per_ms_median_us"), r.get("speedup"), r.get("speedup_p99"), g.get("real_time"),
                     _Raw(_e(comp.get("label", "—"))), r.get("speedup_vs_competitor"), r.get("beats_competitor")))
    parts.append(_table(["scenario", "ref median µs", "ref p99 µs", "GSBM median µs/step", "GSBM p99 µs/step",
                         "cascade core median µs", "GSBM µs per sim. ms", "speed-up", "speed-up p99", "GSBM p99 < 1 ms",
                         "competitor (as accurate)", "speed-up vs it", "faster"], rows))
    b = doc.get("batch") or {}
    if b:
        parts.append(f"<p>Batch of {_num(b.get('instances'))}: reference {_num(b.get('reference', {}).get('sim_ms_per_second'))}"
                     f" simulated vehicle-ms/s, GSBM {_num(b.get('gsbm', {}).get('sim_ms_per_second'))} "
                     f"(ratio {_num(b.get('speedup'))}).</p>")
    if figure is not None:
        parts.append(_img(figure, "per-step compute time against the 1 ms budget"))
    return "\n".join(parts)


_CSS = """body{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:13px}td,th{border:1px solid #bbb;padding:3px 7px;text-align:right}
th{background:#eee}td:first-child{text-align:left}tr.bad td{background:#fde4e4}
img{max-width:100%}figure{margin:1em 0}figcaption{font-size:12px;color:#666}.missing{color:#a33}"""


@writes_study("report")
def write_report(study_dir: str | Path) -> Path:
    """Write ``study_dir/report.html`` from what the study holds; return its path.

    Reads the ``analysis``, ``refinement``, ``validation`` and ``bench`` sections of
    ``metrics.json`` and the PNG figures in ``figures/`` (DSM figures; ``timing.png`` goes
    with the timing study) and ``validation/``.  Missing sections are listed as "not run".

    Raises
    ------
    ValidationError
        If ``study_dir`` is not a folder, or ``metrics.json`` is not a JSON object.
    """
    root = Path(study_dir)
    if not root.is_dir():
        raise ValidationError(f"write_report: study_dir {str(root)!r} is not a folder.")
    doc = read_metrics(root)
    figs = sorted((root / "figures").glob("*.png")) if (root / "figures").is_dir() else []
    timing = next((p for p in figs if p.name == _TIMING_FIGURE), None)
    val_figs = sorted((root / "validation").glob("*.png")) if (root / "validation").is_dir() else []
    present = {s: bool(doc.get(s)) for s in SECTIONS}
    present["analysis"] = present["analysis"] or any(p is not timing for p in figs)
    missing = [s for s in SECTIONS if not present[s]]
    body = [f"<h1>surrosim study report</h1><p>Study <code>{_e(root.resolve())}</code>.</p>",
            f"<p>Sections not run: {_e(', '.join(missing)) if missing else 'none'}.</p>",
            _analysis(doc.get("analysis"), [p for p in figs if p is not timing]),
            _refinement(doc.get("refinement")),
            _validation(doc.get("validation"), val_figs),
            _bench(doc.get("bench"), timing)]
    text = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>surrosim report: {_e(root.name)}'
            f"</title><style>{_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
    return atomic_write_text(root / REPORT_FILE, text)
