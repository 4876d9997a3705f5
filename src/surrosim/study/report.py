"""A build's self-contained HTML report (``report.html``) and its validation figures.

The report shows what the build folder holds: the study, the decomposition, every map with
the configuration the engine chose (and its evidence, or the override and its reason), the
validation per scenario and output with figures, the resting check, the bench. Figures are
embedded as base64 PNG, so the one file can be mailed or archived alone.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._jsonio import read_json
from .._safeio import atomic_write, atomic_write_text
from ..errors import ModelFileError

__all__ = ["plot_run", "write_report", "REPORT_FILE", "FIGURES"]

REPORT_FILE = "report.html"
#: Folder of the validation figures inside a build.
FIGURES = "validation"


def plot_run(path: Path, title: str, time: np.ndarray, reference: Mapping[str, np.ndarray], model: np.ndarray,
             names: Sequence[str], rows: Mapping[str, Any]) -> Path:
    """Reference against GSBM for each judged output, one panel each, PRE in the panel title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(names)
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 0.6), sharex=True, squeeze=False)
    for ax, (j, c) in zip(axes[:, 0], enumerate(names), strict=True):
        ax.plot(time, reference[c], color="0.2", lw=1.2, label="reference")
        ax.plot(time, model[:, j], color="tab:red", lw=1.0, ls="--", label="GSBM")
        r = rows.get(c, {})
        ax.set_title(f"{c}: max |PRE| {_num(r.get('max_abs_pre'))} %, mean {_num(r.get('mean_abs_pre'))} %",
                     fontsize=9, loc="left")
        ax.tick_params(labelsize=8)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    data = buf.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda fh: fh.write(data))


def _e(x: Any) -> str:
    return html.escape(str(x))


def _num(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "inf"
    if isinstance(v, bool) or not isinstance(v, int | float):
        return _e(v)
    return "inf" if not math.isfinite(v) else format(v, fmt)


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]], bad: Sequence[bool] | None = None) -> str:
    out = ["<table><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for k, r in enumerate(rows):
        cls = ' class="bad"' if bad is not None and bad[k] else ""
        out.append(f"<tr{cls}>" + "".join(f"<td>{c if isinstance(c, _Raw) else _e(c)}</td>" for c in r) + "</tr>")
    return "\n".join(out + ["</table>"])


class _Raw(str):
    """Trusted markup (built here from escaped parts)."""


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{_e(path.name)}" src="data:image/png;base64,{data}">'


def _read(root: Path, name: str) -> Any:
    p = root / name
    return read_json(p, name, error=ModelFileError) if p.is_file() else None


def write_report(root: str | Path) -> Path:
    """Write ``report.html`` from whatever the build folder holds; sections not run say so."""
    root = Path(root)
    study = _read(root, "study.json") or {}
    dec, fit, val, bench, metrics = (_read(root, n) for n in ("decomposition.json", "fit.json", "validation.json",
                                                              "bench.json", "metrics.json"))
    parts = [f"<h1>surrosim study {_e(study.get('name', root.name))}</h1>",
             f"<p>built from {_e(study.get('study_file', '?'))} (SHA-256 {_e(str(study.get('study_sha256', ''))[:12])}"
             f"{', quick budget' if study.get('quick') else ''}).</p>"]
    if metrics:
        parts.append(f"<p><b>accepted: {_e(metrics.get('accepted'))}</b>; GSBM {_num(metrics.get('gsbm_median_us'))} µs "
                     f"median per step, {_num(metrics.get('speedup'))}× the reference"
                     + (f", {_num(metrics.get('speedup_vs_coarse'))}× the fastest accurate coarsened reference"
                        if metrics.get("speedup_vs_coarse") else "") + ".</p>")
    parts.append("<h2>Decomposition</h2>")
    if dec:
        parts.append(_table(["submodel", "members", "external inputs", "outputs"],
                            [[s["name"], ", ".join(s["members"]), ", ".join(s["external_inputs"]), ", ".join(s["outputs"])]
                             for s in dec["submodels"]]))
        torn = dec.get("torn") or []
        parts.append("<p>torn: " + (", ".join(_e(f"{t['consumer']}.{t['port']}") for t in torn) or "none")
                     + f" (tear = {_e(dec.get('tear'))}, threshold {_num(dec.get('threshold'))} % max |PRE|).</p>")
        if dec.get("fmus"):
            parts.append(_table(["FMU", "file, FMI", "outputs taken to depend on every input", "state",
                                 "inputs held at their start"],
                                [[k, f"{f['file']}, FMI {f['fmi_version']}", ", ".join(f["dependencies"]["every_input"])
                                  or "none (all declared)", f["state"],
                                  ", ".join(f"{n} = {v!r}" for n, v in f["held_inputs"].items()) or "none"]
                                 for k, f in dec["fmus"].items()]))
    else:
        parts.append("<p>not run.</p>")
    samp = _read(root, "sample.json")
    parts.append("<h2>Training campaign</h2>")
    if samp:
        subs = samp.get("excited", {})
        parts.append(f"<p>{len(samp.get('runs', []))} runs, {_num(samp.get('seconds'))} s simulated; "
                     f"{sum(len(v) == len(next(iter(subs.values()), [])) for v in subs.values()) if subs else 0} of them "
                     f"excite every input, the others a subset.</p>")
        if samp.get("failed"):
            parts.append(f"<p>The reference failed in {len(samp['failed'])} runs, left out of training "
                         f"(campaign.max_failed = {_num(samp.get('max_failed'))}):</p>")
            parts.append(_table(["run", "error"], [[p, e[:300]] for p, e in samp["failed"].items()], None))
        cov = samp.get("coverage", {})
        parts.append(_table(["judged output", "min", "max", "rows in the fullest of 20 bins"],
                            [[c, _num(v["min"]), _num(v["max"]), f"{v['fullest_bin_share']:.0%}"] for c, v in cov.items()],
                            [v["warn"] for v in cov.values()]))
    else:
        parts.append("<p>not run.</p>")
    parts.append("<h2>Maps (configuration chosen from training data)</h2>")
    if fit:
        rows = []
        for name, s in fit["submodels"].items():
            for k, m in enumerate(s["maps"]):
                c = m.get("chosen") or {}
                rows.append([f"{name}+{k}", m["kind"], c.get("family", "?"), m["stride"], ", ".join(m["outputs"]),
                             _num(c.get("score")), _num(c.get("latency_median_us")),
                             s.get("override") or "automatic"])
        parts.append(_table(["map", "kind", "family", "stride", "outputs", "free-run score (training folds)",
                             "latency µs", "configuration"], rows))
        for name, s in fit["submodels"].items():
            ev = s.get("evidence") or {}
            parts.append(f"<details><summary>{_e(name)}: evidence</summary><pre>{_e(json.dumps(ev, indent=1))}</pre></details>")
    else:
        parts.append("<p>not run.</p>")
    parts.append("<h2>Validation (free run, held-out scenarios)</h2>")
    if val:
        acc = val.get("acceptance", {})
        parts.append(f"<p>acceptance: max |PRE| ≤ {_num(acc.get('max_abs_pre'))} %, mean ≤ {_num(acc.get('mean_abs_pre'))} % "
                     f"per output and scenario; accepted: <b>{_e(val.get('accepted'))}</b>.</p>")
        runs = dict(val.get("scenarios", {}))
        if "free_run" in val:
            runs["long free run"] = val["free_run"]
        for name, sc in runs.items():
            outs = sc["outputs"]
            parts.append(f"<h3>{_e(name)}</h3>")
            parts.append(_table(["output", "max |PRE| %", "mean |PRE| %", "floor"],
                                [[o, _num(r["max_abs_pre"]), _num(r["mean_abs_pre"]), _num(r["floor"])]
                                 for o, r in outs.items()], [not r["accepted"] for r in outs.values()]))
            fig = root / FIGURES / f"{_file_name(name)}.png"
            if fig.is_file():
                parts.append(_img(fig))
        rest = val.get("resting") or {}
        if "skipped" in rest:
            parts.append(f"<h3>resting check</h3><p>skipped: {_e(rest['skipped'])}</p>")
        elif rest:
            parts.append(f"<h3>resting check</h3><p>{_e(rest['starts'])} starts (the first undisturbed, the others "
                         f"after a {_num(rest.get('pulse_s'))} s pulse of the inputs, then the inputs at rest), "
                         f"{_num(rest['seconds'])} s each in all: passed <b>{_e(rest['passed'])}</b>.</p>")
            parts.append(_table(["output", "reference end", "GSBM end (worst start)", "tolerance"],
                                [[o["output"], _num(o["reference"]), _num(o["worst_end"]), _num(o["tolerance"])]
                                 for o in rest["outputs"]], [not o["returned"] for o in rest["outputs"]]))
    else:
        parts.append("<p>not run.</p>")
    parts.append("<h2>Timing (one run, same machine)</h2>")
    if bench:
        rows = [["reference", _num(bench["reference"]["median_us"]), _num(bench["reference"]["p99_us"]), "1"],
                ["GSBM", _num(bench["gsbm"]["median_us"]), _num(bench["gsbm"]["p99_us"]), _num(bench["speedup"])]]
        for c in bench.get("coarse", []):
            if "failed" in c:
                rows.append([f"reference dt = {c['dt']:g} s", "failed", _e(c["failed"])[:80], ""])
            else:
                rows.append([f"reference dt = {c['dt']:g} s (max |PRE| {_num(c['worst_max_abs_pre'])} %)",
                             _num(c["median_us"]), _num(c["p99_us"]), ""])
        parts.append(_table(["model", "median µs per step", "p99 µs", "speed-up (median)"], rows))
        parts.append(f"<p>scenario {_e(bench.get('scenario'))}, {_e(bench.get('steps'))} steps; budget "
                     f"{_num(bench.get('budget_us'))} µs per step, GSBM p99 within it: {_e(bench.get('within_budget'))}.</p>")
        up = bench.get("startup")
        if up:
            parts.append(_table(["start (a new process)", "launch to first step (s)", "imports (s)", "loading (s)",
                                 "first step (s)"],
                                [[f"{k}: step {'loaded from the cache' if v['cache'].get('loaded') else 'compiled'}",
                                  _num(v["first_step_s"]), _num(v["import_s"]), _num(v["load_s"]), _num(v["step_s"])]
                                 if "failed" not in v else [k, "failed", _e(v["failed"])[:80], "", ""]
                                 for k, v in up.items()]))
        scaling = (bench.get("batch") or {}).get("scaling")
        if scaling:
            ref = bench["batch"].get("reference_steps_per_second")
            parts.append(f"<p>Many instances at once (<code>GSBM.simulate</code> over a batch, "
                         f"{_e(bench['batch'].get('workers'))} CPU thread(s)); the reference: one instance stepping, "
                         f"{_num(ref)} steps/s.</p>")
            parts.append(_table(["instances", "steps each", "instance-steps per second", "over one reference"],
                                [[str(r["instances"]), str(r["steps_per_instance"]), _num(r["instance_steps_per_second"]),
                                  _num(r["instance_steps_per_second"] / ref) if ref else ""] for r in scaling]))
        loop = bench.get("loop")
        if loop:
            rows = [[f"free run, {k} loop", _num(v["interval_us"]["p50"]), _num(v["compute_us"]["p50"]),
                     _num(v["own_us"]["p50"]), _num(v["own_us"]["p99"]), "", ""] for k, v in loop["free"].items()]
            rows += [[f"paced run {i + 1} ({r['loop']}, {_num(r['seconds'])} s)", "", _num(r["compute_us"]["p50"]),
                      "", "", f"{r['misses']} ({r['compute_misses']} compute, {r['stall_misses']} stall)",
                      _num(r["lateness_us"]["max"])] for i, r in enumerate(loop["paced"])]
            parts.append("<p>The real-time loop (as <code>surrosim realtime</code> runs it; µs per step, medians "
                         "unless said): the loop's own cost is start to next start less the step's compute.</p>")
            parts.append(_table(["run", "step to step", "compute", "loop's own", "own p99", "misses",
                                 "max lateness"], rows))
    else:
        parts.append("<p>not run.</p>")
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto}table{border-collapse:collapse;margin:.5em 0}"
             "td,th{border:1px solid #bbb;padding:2px 6px;font-size:90%}tr.bad td{background:#fdd}img{max-width:100%}")
    doc = (f"<!doctype html><html><head><meta charset='utf-8'><title>surrosim {_e(study.get('name', ''))}</title>"
           f"<style>{style}</style></head><body>" + "\n".join(parts) + "</body></html>\n")
    return atomic_write_text(root / REPORT_FILE, doc)


def _file_name(key: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in key)
