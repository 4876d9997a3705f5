"""The surrosim command: parse, call one library function, print with Rich. No logic here."""

from __future__ import annotations

import json
import math
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from . import __version__
from ._jsonio import to_json_text
from .errors import SurrosimError

app = typer.Typer(
    name="surrosim",
    help="Decomposition-assisted surrogate models that make multi-subsystem simulations real-time.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()
err = Console(stderr=True)


def _fail(exc: Exception) -> None:
    # user text (file names, keys, scenario names) is escaped: Rich must not read it as markup
    err.print(f"[bold red]error:[/] {escape(str(exc))}", soft_wrap=True)
    raise typer.Exit(2)


def _say(text: str) -> None:
    """Print plain text (no markup) on stdout."""
    console.print(text, markup=False, highlight=False, soft_wrap=True)


def _check_count(flag: str, value: int | None, low: int) -> None:
    if value is not None and value < low:
        raise SurrosimError(f"{flag} {value}: expected a whole number >= {low}.")


_SCHEDULER_HELP = ("Dask scheduler ADDRESS (tcp://host:8786): run there instead of local processes; the workers "
                   "need surrosim, the model and the study's paths (docs/build.md, On a Dask cluster).")
_STORAGE_HELP = ("Optuna storage for the fit's trials, shared by every process fitting the same data: a journal file "
                 "(journal:///shared/trials.log or a plain path) or a database URL (sqlite:///trials.db).")


def _check_cluster(scheduler: str | None, storage: str | None) -> None:
    """Refuse a scheduler address or an Optuna storage of no known form before any long work."""
    from .sampling.parallel import check_scheduler_address
    from .surrogates.studies import check_storage_url

    check_scheduler_address(scheduler, "--scheduler")
    check_storage_url(storage, "--optuna-storage")


def _probe_folder(flag: str, path: Path, folder: Path) -> None:
    """Make ``folder`` now, as the write would, and prove it writable with a probe file."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        where = "it" if folder == path else repr(str(folder))
        raise SurrosimError(f"{flag} {str(path)!r}: cannot write into {where} ({exc.strerror or exc}).") from None


def _check_out(flag: str, path: Path | None) -> None:
    """Refuse an output path that cannot be written, before any long work."""
    if path is None:
        return
    if path.exists() and not path.is_file():
        raise SurrosimError(f"{flag} {str(path)!r}: is a directory or another non-file, expected a file name.")
    _probe_folder(flag, path, path.parent)


def _check_finished(df, what: str) -> None:
    """Refuse a finished run whose numeric columns hold NaN or infinity (nothing is written then)."""
    import numpy as np

    values = df.select_dtypes("number").to_numpy()
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        k, j = (int(i) for i in bad[0])
        col = df.select_dtypes("number").columns[j]
        raise SurrosimError(f"simulate: {what} went non-finite: {col!r} = {float(values[k, j])!r} at row {k}; nothing "
                            "was written.")


def _check_out_dir(flag: str, path: Path | None) -> None:
    """Refuse an output folder that cannot be written, before any long work (it is created now)."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise SurrosimError(f"{flag} {str(path)!r}: is a file or another non-folder, expected a folder to write into.")
    _probe_folder(flag, path, path)


@contextmanager
def _progress(label: str):
    """A Rich progress bar fed by a library ``progress(done, total, what)`` callback."""
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=err, transient=False) as bar:
        task = bar.add_task(label, total=None)

        def update(done: int, total: int, what: str = "") -> None:
            text = f"{label}: {what}" if what else label
            bar.update(task, completed=done, total=total, description=escape(text))

        yield update


@app.callback()
def _main() -> None:
    """surrosim: analyse, decompose, sample, fit, assemble, validate, benchmark, run in real time."""


@app.command()
def version() -> None:
    """Print the surrosim version."""
    _say(f"surrosim {__version__}")


@app.command()
def scenarios(
    check: Annotated[Path | None, typer.Option("--check", help="Validate a scenario file and report every problem.")] = None,
    export: Annotated[str | None, typer.Option("--export", help="Write this bundled scenario to --out.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Scenario file written by --export; with --held-out, the folder to write into.")] = None,
    held_out: Annotated[Path | None, typer.Option("--held-out", help="Write fresh held-out scenarios of this study file into the folder --out: inputs of kinds its training does not use, drawn with --seed.")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="With --held-out: the seed of the draw (refused if training uses it).")] = None,
    count: Annotated[int, typer.Option("--count", help="With --held-out: how many scenarios.")] = 4,
    duration: Annotated[float | None, typer.Option("--duration", help="With --held-out: seconds each (default the study's campaign.duration).")] = None,
) -> None:
    """List the bundled scenarios, check a scenario file, export a bundled one as a file, or write
    fresh held-out scenarios for a study file (--held-out STUDY.toml --seed S --out DIR)."""
    from ._lock import file_lock
    from .vehicle import get_scenario, list_scenarios, load_scenario, save_scenario

    try:
        if held_out is not None:
            from .study import Study, write_held_out

            if seed is None or out is None:
                raise typer.BadParameter("--held-out needs --seed S (a seed training does not use) and --out DIR")
            _check_count("--count", count, 1)
            _check_out_dir("--out", out)
            with file_lock(out / "held-out", "scenarios --held-out"):
                paths = write_held_out(Study.from_toml(held_out, check_system=False, check_scenarios=False), out,
                                       count, seed,
                                       duration=duration)
            _say(f"wrote {len(paths)} held-out scenarios: " + ", ".join(str(p) for p in paths))
            _say("list them in validation.scenarios before the next fit, and never choose a setting by them "
                 "(docs/study-format.md, Validation)")
            return
        if check is not None:
            sc = load_scenario(check)
            console.print(f"[green]ok[/] {escape(str(check))}: scenario {escape(repr(sc.name))}, {sc.duration:g} s, "
                          f"{len(sc.time)} driver points, road {'flat' if sc.road.is_flat else 'profiled'}",
                          highlight=False, soft_wrap=True)   # one line whatever the terminal's width
            return
        if export is not None:
            if out is None:
                raise typer.BadParameter("--export needs --out FILE.json")
            _check_out("--out", out)
            with file_lock(out, "scenarios --export"):
                save_scenario(get_scenario(export), out)
            _say(f"wrote {out}")
            return
    except SurrosimError as exc:
        _fail(exc)
    table = Table(title="bundled scenarios")
    table.add_column("name")
    table.add_column("description")
    for name, desc in list_scenarios().items():
        table.add_row(escape(name), escape(desc))
    console.print(table)


@app.command()
def simulate(
    scenarios: Annotated[list[str], typer.Argument(help="Bundled scenario name, or a scenario file (.json); several run in one process, the model loaded once. A file named like a bundled scenario needs a path, e.g. ./bump. For a study: its version-2 scenario files.")],
    out: Annotated[Path, typer.Option("--out", help="One scenario: the time series to write (.csv or .parquet). Several: a folder, one file per scenario named after it (see --format).")],
    model: Annotated[str, typer.Option("--model", help="'reference', a study directory holding a GSBM, or a build of a study file (surrosim build STUDY.toml --out DIR): its GSBM from its recorded initial state.")] = "reference",
    study: Annotated[Path | None, typer.Option("--study", help="With --model reference: run this study's reference (a study file, or a build folder of one) on a version-2 scenario; same columns as the GSBM of its build.")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="Also draw the main outputs to this PNG (the bundled vehicle, one scenario).")] = None,
    params: Annotated[Path | None, typer.Option("--params", help="Parameter file for the reference: the vehicle's (bundled params.json format), or with --study STUDY.toml the study model's.")] = None,
    fmt: Annotated[str | None, typer.Option("--format", help="With several scenarios: the files' format, csv (default) or parquet.")] = None,
) -> None:
    """Run a model over one or more scenarios and write their time series (SI units, radians).

    On a study: `--model BUILD` (the GSBM) or `--model reference --study STUDY.toml|BUILD` write the same columns: time, the study's inputs, its judged outputs.
    """
    try:
        targets = _simulate_targets(scenarios, out, plot, fmt)
    except SurrosimError as exc:
        _fail(exc)
    if study is not None or _is_build(model):
        _simulate_study(targets, out, model, study, plot, params)
        return
    from .vehicle import get_scenario, simulate_scenario

    try:
        for scenario, _ in targets:
            _refuse_study_scenario(scenario, model)
        if model != "reference" and not Path(model).is_dir():
            raise SurrosimError(f"--model {model!r}: expected 'reference' or a study directory (from surrosim fit).")
        if params is not None and model != "reference":
            raise SurrosimError(f"--params {str(params)!r}: a GSBM carries the parameters it was built with; "
                                "--params applies to --model reference.")
        system = None
        if params is not None:
            from .vehicle import build_reference

            system = build_reference(params)   # checked before anything is written
        _probe_targets(targets, out)
        _check_out("--plot", plot)
        with _progress("simulate") as progress:
            n = len(targets)
            progress(0, 2 * n, "building " + (targets[0][0] if n == 1 else f"{n} scenarios"))
            built = [get_scenario(scenario, system=system) for scenario, _ in targets]   # every file checked first
            if model == "reference":
                def run(sc):
                    df = simulate_scenario(sc, system=system)
                    _check_finished(df, f"the reference on scenario {sc.name!r}")
                    return df
            else:
                from .pipeline.assemble import VehicleGSBM, simulate_gsbm

                gsbm = VehicleGSBM(Path(model), road=built[0].road, initial_speed=built[0].initial_speed)

                def run(sc):   # free run, road located from the GSBM's own distance; the model loaded once
                    return simulate_gsbm(gsbm, sc)

            def each(k: int, sc):
                progress(n + k, 2 * n, f"running {sc.name} ({sc.duration:g} s)")
                return run(sc)

            df = _run_targets(targets, (each(k, sc) for k, sc in enumerate(built)))
            progress(2 * n, 2 * n, "done")
        if plot is not None:
            from .vehicle.plot import plot_outputs

            plot_outputs(df, plot, title=f"{built[0].name}: {model}", label="reference" if model == "reference" else "GSBM")
    except SurrosimError as exc:
        _fail(exc)


def _simulate_targets(scenarios: list[str], out: Path, plot: Path | None, fmt: str | None) -> list[tuple[str, Path]]:
    """(scenario, output file) per scenario: ``out`` itself for one, ``out/<name>.<format>`` for several.

    Only names and flags are checked here; the folders are probed (:func:`_probe_targets`) after
    the model's own checks, so a refused command creates nothing.
    """
    if len(scenarios) == 1:
        if fmt is not None:
            raise SurrosimError(f"--format {fmt!r} applies to several scenarios; with one, the --out file's suffix "
                                "(.csv or .parquet) says the format.")
        if out.suffix not in (".csv", ".parquet"):
            raise SurrosimError(f"--out {str(out)!r}: expected a .csv or .parquet file name.")
        return [(scenarios[0], out)]
    if fmt not in (None, "csv", "parquet"):
        raise SurrosimError(f"--format {fmt!r}: expected 'csv' or 'parquet'.")
    if plot is not None:
        raise SurrosimError(f"--plot {str(plot)!r} draws one scenario; run that one alone to plot it.")
    if out.suffix in (".csv", ".parquet"):
        raise SurrosimError(f"--out {str(out)!r}: with {len(scenarios)} scenarios --out is a folder (one file per "
                            "scenario), not a file name.")
    ext = fmt or "csv"
    names = [Path(s).stem for s in scenarios]
    folded = [n.casefold() for n in names]   # one file on a case-insensitive file system
    twice = sorted({n for n, f in zip(names, folded, strict=True) if folded.count(f) > 1})
    if twice:
        raise SurrosimError(f"simulate: several scenarios would write {', '.join(repr(f'{n}.{ext}') for n in twice)} "
                            f"in {str(out)!r}; give each scenario once, or run them into different folders.")
    return [(s, out / f"{n}.{ext}") for s, n in zip(scenarios, names, strict=True)]


def _probe_targets(targets: list[tuple[str, Path]], out: Path) -> None:
    """Refuse output files that cannot be written (the folder of several is created now)."""
    if len(targets) > 1:
        _check_out_dir("--out", out)
    for _, path in targets:
        _check_out("--out", path)


def _run_targets(targets: list[tuple[str, Path]], frames: Any) -> Any:
    """Write each scenario's table (``frames``: one per target, run on demand) under its file's lock.

    With several scenarios, a failure names the scenario and the files written before it, and
    warnings name their scenario. Returns the last table.
    """
    from ._lock import file_lock

    several, done, df = len(targets) > 1, [], None
    it = iter(frames)
    for scenario, path in targets:
        try:
            with file_lock(path, "simulate"):
                df = next(it)
                _write_table(df, path)
        except SurrosimError as exc:
            if not several:
                raise
            raise SurrosimError(f"scenario {scenario!r}: {exc}"
                                + (f" (written before it: {', '.join(str(p) for p in done)})" if done else
                                   " (nothing written)")) from exc
        done.append(path)
        dt = float(df["time"].iloc[1]) if len(df) > 1 else None
        for e in df.attrs.get("outside_envelope", []):
            _warn((f"{scenario}: " if several else "") + e.describe(dt, len(df)))
        for note in df.attrs.get("notes", []):
            _warn((f"{scenario}: " if several else "") + note)
        _say(f"wrote {path} ({len(df)} rows, {len(df.columns)} columns)")
    return df


def _write_table(df, out: Path) -> None:
    """Write a time series atomically as CSV or Parquet (by ``out``'s suffix)."""
    from ._safeio import atomic_write

    if out.suffix == ".csv":
        atomic_write(out, lambda fh: fh.write(df.to_csv(index=False).encode()))
    else:
        atomic_write(out, lambda fh: df.to_parquet(fh, index=False))


def _is_build(model: str | Path) -> bool:
    from .study import is_build

    return model != "reference" and is_build(model)


def _refuse_study_scenario(scenario: str, model: str) -> None:
    """A version-2 (study) scenario given to the vehicle's paths: say what it needs."""
    from .study.built import scenario_version

    if scenario_version(scenario) == 2:
        what = "--model reference" if model == "reference" else f"--model {model!r} (not a build of a study file)"
        raise SurrosimError(f"{scenario!r} is a study's scenario (version 2) and {what} runs the bundled vehicle; "
                            "give --model BUILD (a folder from `surrosim build STUDY.toml`) or --model reference "
                            "--study STUDY.toml.")


def _warn(text: str) -> None:
    err.print(f"[yellow]warning:[/] {escape(text)}", soft_wrap=True, highlight=False)


def _simulate_study(targets: list[tuple[str, Path]], out: Path, model: str, study: Path | None, plot: Path | None,
                    params: Path | None) -> None:
    from .study import run_scenarios

    try:
        if plot is not None:
            raise SurrosimError(f"--plot {str(plot)!r}: draws the bundled vehicle's outputs; on a study, compare the "
                                "written columns, or see the build's validation/*.png.")
        _probe_targets(targets, out)
        with _progress("simulate") as progress:
            n = len(targets)
            progress(0, n, "checking " + (targets[0][0] if n == 1 else f"{n} scenarios"))
            frames = run_scenarios([s for s, _ in targets], model=model, study=study, params=params)

            def each():
                for k, ((scenario, _), df) in enumerate(zip(targets, frames, strict=True)):
                    progress(k, n, f"running {scenario}")
                    yield df

            _run_targets(targets, each())
            progress(n, n, "done")
    except SurrosimError as exc:
        _fail(exc)


@app.command()
def bench(
    study: Annotated[Path | None, typer.Argument(help="Study directory: time its GSBM against the reference (paper 5.7).")] = None,
    model: Annotated[str, typer.Option("--model", help="'reference' alone, or a study directory (same as STUDY).")] = "reference",
    scenario: Annotated[list[str] | None, typer.Option("--scenario", help="Bundled name or file (./NAME for a file named like a bundled one); repeatable.")] = None,
    runs: Annotated[int, typer.Option(help="Runs per scenario (with --dsm: per size, median reported).")] = 4,
    samples: Annotated[int, typer.Option(help="Steps timed per run (0: all).")] = 1000,
    batch: Annotated[int, typer.Option(help="Vehicles in the batch-throughput run (0: skip).")] = 64,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
    dsm: Annotated[list[int] | None, typer.Option("--dsm", help="Instead: time `analyze --dsm` on a seeded random DSM of N elements (4 edges each); repeatable.")] = None,
    loop_seconds: Annotated[float | None, typer.Option("--loop-seconds", help="On a build of a study file: seconds of each paced run of the real-time loop (default 20; 1 on a quick build).")] = None,
    loop_runs: Annotated[int | None, typer.Option("--loop-runs", help="On a build of a study file: paced runs of the real-time loop (default 3; 1 on a quick build).")] = None,
) -> None:
    """Per-step compute time (median, p99) per scenario; with a study, the GSBM against the reference and a coarsened reference."""
    target = study if study is not None else (None if model == "reference" else Path(model))
    if target is not None and (target / "study.json").is_file() and not dsm:   # a build of a study file
        from .study import bench_built

        try:
            if loop_seconds is not None and not (math.isfinite(loop_seconds) and 0 < loop_seconds <= 3600):
                raise SurrosimError(f"--loop-seconds {loop_seconds!r}: expected seconds in (0, 3600].")
            if loop_runs is not None:
                _check_count("--loop-runs", loop_runs, 1)
            res = bench_built(target, loop_seconds=loop_seconds, loop_runs=loop_runs)
        except SurrosimError as exc:
            _fail(exc)
        if as_json:
            console.print_json(to_json_text(res))
        else:
            from .study.engine import format_batch, format_loop, loop_metrics

            _say(f"{res['scenario']} ({res['steps']} steps): GSBM {res['gsbm']['median_us']:.2f} us median, "
                 f"{res['gsbm']['p99_us']:.2f} us p99; reference {res['reference']['median_us']:.2f} / "
                 f"{res['reference']['p99_us']:.2f} us: {res['speedup']:.1f}x"
                 + (f"; {res['speedup_vs_coarse']:.1f}x the fastest accurate coarsened reference"
                    if res.get("speedup_vs_coarse") else "; no coarsened reference met the acceptance"))
            up = {k: v for k, v in (res.get("startup") or {}).items() if "first_step_s" in v}
            if up:
                _say("a new process reaches its first step in " +
                     ", ".join(f"{v['first_step_s']:.1f} s {k}" for k, v in up.items()))
            if res.get("loop"):
                _say(format_loop(loop_metrics(res["loop"])))
            if (res.get("batch") or {}).get("scaling"):
                _say(format_batch({str(r["instances"]): r["instance_steps_per_second"] for r in res["batch"]["scaling"]}))
        return
    try:
        if loop_seconds is not None or loop_runs is not None:
            raise SurrosimError(f"{'--loop-seconds' if loop_seconds is not None else '--loop-runs'} applies to a build "
                                "of a study file (surrosim build STUDY.toml --out DIR), not to the bundled vehicle's study.")
        _check_count("--runs", runs, 1)
        _check_count("--samples", samples, 0)
        _check_count("--batch", batch, 0)
        for n in dsm or ():
            _check_count("--dsm", n, 2)
        if dsm and (target is not None or scenario):
            raise SurrosimError("--dsm times the decomposition of random DSMs alone: give it without a study, "
                                "--model or --scenario.")
        if dsm:
            from .decompose.bench import bench_decompose

            rows = bench_decompose(dsm, repeats=runs)
            if as_json:
                console.print_json(json.dumps(rows))
                return
            t = Table(title="decomposition of random DSMs (s, median: wall / CPU)")
            for c in ("elements", "edges", "largest block", "sequence", "analyze (in process)", "command", "feedback marks"):
                t.add_column(c, justify="right")
            for r in rows:
                t.add_row(str(r["elements"]), str(r["edges"]), str(r["largest_block"]),
                          *(f"{r[k + '_s']:.2f} / {r[k + '_cpu_s']:.2f}" for k in ("sequence", "analyze", "command")),
                          f"{r['feedback_marks_original']} -> {r['feedback_marks']}")
            console.print(t)
            return
        if target is not None:
            from .pipeline.bench import bench_study, format_bench

            if not target.is_dir():
                raise SurrosimError(f"bench: study {str(target)!r} is not a directory (expected one from surrosim build).")
            with _progress("bench") as progress:
                res = bench_study(target, scenarios=tuple(scenario) if scenario else _validation_names(), runs=runs,
                                  samples=samples or None, batch=batch, progress=progress)
            if as_json:
                console.print_json(to_json_text(res))   # inf -> null: strict JSON
            else:
                typer.echo(format_bench(res))
            return
        from .pipeline.bench import bench_reference

        with _progress("bench") as progress:
            res = bench_reference(scenario or None, runs=runs, samples=samples or None, batch=batch, progress=progress)
    except SurrosimError as exc:
        _fail(exc)
    if as_json:
        console.print_json(to_json_text(res))
        return
    t = Table(title="reference model: single-vehicle step (µs)")
    for c in ("scenario", "median", "p99", "max", "iterations/step", "< 1 ms p99"):
        t.add_column(c, justify="right" if c != "scenario" else "left")
    for r in res["scenarios"]:
        t.add_row(escape(str(r["scenario"])), f"{r['median_us']:.1f}", f"{r['p99_us']:.1f}", f"{r['max_us']:.0f}",
                  f"{r['mean_iterations']:.2f}", "yes" if r["real_time"] else "no")
    console.print(t)
    if "batch" in res:
        b = res["batch"]
        _say(f"batch: {b['instances']} vehicles x {b['steps_per_instance']} steps in {b['seconds']:.2f} s = "
                      f"{b['instance_steps_per_second']:.3g} vehicle-steps/s")


def _validation_names() -> tuple[str, ...]:
    from .vehicle.scenarios import VALIDATION_SCENARIOS

    return tuple(VALIDATION_SCENARIOS)


@app.command()
def validate(
    study: Annotated[Path, typer.Argument(help="Study directory holding an assembled GSBM.")],
    files: Annotated[list[Path] | None, typer.Argument(help="Further scenario files to validate on.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Folder for validation/*.png and metrics.json (default: the study).")] = None,
    max_pre: Annotated[float, typer.Option("--max-pre", help="Acceptance: largest max |PRE| (%).")] = 20.0,
    mean_pre: Annotated[float, typer.Option("--mean-pre", help="Acceptance: largest mean |PRE| (%).")] = 10.0,
    free_run: Annotated[float, typer.Option("--free-run", help="Seconds of the long free run (0: skip).")] = 600.0,
    no_lane_change: Annotated[bool, typer.Option("--no-lane-change", help="Skip the closed-loop lane change.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """GSBM against the reference in free run on the validation scenarios: PRE, acceptance, figures (paper 5.6)."""
    from .pipeline.validate import format_validation, validate_study

    if (study / "study.json").is_file():   # a build of a study file: its own scenarios and acceptance
        _validate_built(study, files, out, as_json)
        return
    try:
        if not study.is_dir():
            raise SurrosimError(f"validate: study {str(study)!r} is not a directory (expected one from surrosim build).")
        with _progress("validate") as progress:
            res = validate_study(study, files or (), out_dir=out, acceptance=(max_pre, mean_pre),
                                 free_run_seconds=free_run, lane_change=not no_lane_change, progress=progress)
    except SurrosimError as exc:
        _fail(exc)
    if as_json:
        console.print_json(to_json_text(res))   # inf -> null: strict JSON
    else:
        typer.echo(format_validation(res))
    if res["diverged"]:
        _fail(SurrosimError(f"validate: the GSBM went non-finite on {res['diverged']}; see above."))


def _validate_built(root: Path, files: list[Path] | None, out: Path | None, as_json: bool) -> None:
    from .study import format_validation, validate_built

    try:
        if files or out is not None:
            raise SurrosimError(f"validate: {str(root)!r} is a build of a study file; it validates on the study's own "
                                "scenarios and acceptance (validation.* in the study file), into the build folder.")
        res = validate_built(root)
    except SurrosimError as exc:
        _fail(exc)
    if as_json:
        console.print_json(to_json_text(res))
    else:
        _say(format_validation(res))


@app.command()
def build(
    study_file: Annotated[Path | None, typer.Argument(metavar="[STUDY.toml]", help="A study file (docs/study-format.md); default: the bundled vehicle.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Study directory (resumed if a build was interrupted there); default runs/vehicle, or runs/<study name>.")] = None,
    quick: Annotated[bool, typer.Option("--quick", help="CI budget: short campaign, small maps, short validation (~3 min).")] = False,
    seed: Annotated[int, typer.Option(help="Seed of every random choice (the vehicle; a study file holds its own seeds).")] = 0,
    workers: Annotated[int | None, typer.Option(help="Local sampling processes (default: CPU count).")] = None,
    stage: Annotated[list[str] | None, typer.Option("--stage", help="Run only this stage (repeatable); the earlier ones must have run.")] = None,
    params: Annotated[Path | None, typer.Option("--params", help="With STUDY.toml: the model's parameter file, instead of the study's system.params.")] = None,
    scheduler: Annotated[str | None, typer.Option("--scheduler", help=_SCHEDULER_HELP)] = None,
    optuna_storage: Annotated[str | None, typer.Option("--optuna-storage", help=_STORAGE_HELP)] = None,
) -> None:
    """The whole pipeline: analyze, sample, fit, assemble, (refine,) validate, bench, report."""
    if study_file is not None:
        _build_study(study_file, out, quick, workers, stage, params, scheduler, optuna_storage)
        return
    if params is not None:
        _fail(SurrosimError(f"--params {str(params)!r}: the bundled vehicle's build uses its bundled parameters; "
                            "give the parameter file to a study file's system.params, or to `surrosim simulate --params`."))
    from .pipeline.build import STAGES, build_vehicle

    out = out if out is not None else Path("runs/vehicle")
    try:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TimeElapsedColumn(), console=err) as bar:
            tasks = {s: bar.add_task(s, total=None, start=False) for s in STAGES if not stage or s in stage}

            def update(name: str, done: int, total: int, what: str = "") -> None:
                t = tasks[name]
                bar.start_task(t)
                bar.update(t, completed=done, total=total, description=escape(f"{name}: {what}" if what else name))

            _check_cluster(scheduler, optuna_storage)
            res = build_vehicle(out, quick=quick, seed=seed, workers=workers, scheduler=scheduler,
                                optuna_storage=optuna_storage, stages=tuple(stage) if stage else None, progress=update)
    except SurrosimError as exc:
        _fail(exc)
    t = Table(title=escape(f"built {res.root}"))
    for c in ("stage", "seconds", "budget s", "result"):
        t.add_column(c)
    for name, info in res.stages.items():
        extra = {k: v for k, v in info.items() if k not in ("wall_s", "budget_s", "over_budget", "figures", "rows")}
        t.add_row(name, f"{info['wall_s']:.0f}", str(info["budget_s"]), escape(json.dumps(extra, default=str)[:80]))
    console.print(t)
    _say(f"report: {res.report}\nmetrics: {res.metrics}")


def _build_study(study_file: Path, out: Path | None, quick: bool, workers: int | None, stage: list[str] | None,
                 params: Path | None, scheduler: str | None = None, optuna_storage: str | None = None) -> None:
    from .study import Study, build_study, format_metrics

    _check_count("--workers", workers, 1)
    try:
        _check_cluster(scheduler, optuna_storage)
        study = Study.from_toml(study_file, params=params)
        res = build_study(study, out, quick=quick, workers=workers, stages=tuple(stage) if stage else None,
                          log_stage=lambda s, what: err.print(escape(f"{s}: {what}")), scheduler=scheduler,
                          optuna_storage=optuna_storage)
    except SurrosimError as exc:
        _fail(exc)
    _say(format_metrics(res))
    if res.metrics and res.metrics.get("accepted") is False:
        _fail(SurrosimError(f"build: the GSBM in {str(res.root)!r} does not meet the study's acceptance; see above."))


@app.command()
def init(
    out: Annotated[Path, typer.Option("--out", help="Study file to write (refused if it exists).")],
    system: Annotated[str | None, typer.Option("--system", help="The system factory, 'package.module:function' (importable from the current folder).")] = None,
    fmu: Annotated[list[Path] | None, typer.Option("--fmu", help="A co-simulation FMU of the system (repeat for each; instead of --system).")] = None,
    name: Annotated[str | None, typer.Option("--name", help="Study name (default: the factory's module, or the study file's folder).")] = None,
    scenarios: Annotated[int, typer.Option("--scenarios", help="With --fmu: held-out validation scenarios to write into validation/ beside the study.")] = 4,
) -> None:
    """Write a commented study file for a system (--system) or for FMUs (--fmu a.fmu --fmu b.fmu): inputs,
    units and ranges from the ports; with --fmu, outputs connected to inputs of the same name and held-out
    scenarios written."""
    from .study import init_fmu_study, init_study

    if (system is None) == (not fmu):
        _fail(SurrosimError("init: give either --system module:function or --fmu file.fmu (repeated), not both "
                            "and not neither."))
    try:
        _check_count("--scenarios", scenarios, 0)
        if fmu:
            path = init_fmu_study(list(fmu), out, name=name, scenarios=scenarios)
        else:
            path = init_study(system, out, name=name)
    except SurrosimError as exc:
        _fail(exc)
    if fmu:
        _say(f"wrote {path}" + (f" and {scenarios} held-out scenarios in {path.parent / 'validation'}" if scenarios else "")
             + f": check the ranges, the connections and the judged outputs, then `surrosim build {path}`")
    else:
        _say(f"wrote {path}: fill in the outputs to judge, the campaign and the validation scenarios, then "
             f"`surrosim build {path}`")


@app.command("export-fmu")
def export_fmu(
    study: Annotated[Path, typer.Argument(help="Study directory holding models/gsbm.npz (assembled if absent), or a build of a study file (its gsbm.npz and initial.json).")],
    out: Annotated[Path, typer.Option("--out", help="Target .fmu file.")],
    initial_speed: Annotated[float | None, typer.Option("--initial-speed", help="The vehicle: default start speed (m/s; default 0).")] = None,
    also_speed: Annotated[list[float] | None, typer.Option("--also-speed", help="The vehicle: further start speeds (m/s) the FMU accepts; repeatable.")] = None,
) -> None:
    """Export the study's GSBM as an FMI 2.0 co-simulation FMU.

    The vehicle: driver and road inputs, 1 ms step. A build of a study file: the study's inputs and judged outputs by name, its system.dt, starting from the build's initial.json.
    """
    from ._lock import file_lock

    try:
        built = _is_build(study)
        if built and (initial_speed is not None or also_speed):
            flag = "--initial-speed" if initial_speed is not None else "--also-speed"
            raise SurrosimError(f"{flag}: a start speed is the bundled vehicle's; the FMU of the study build "
                                f"{str(study)!r} starts from the state its build recorded (initial.json).")
        _check_out("--out", out)
        with file_lock(out, "export-fmu"):
            if built:
                from .study import export_built_fmu

                path = export_built_fmu(study, out)
            else:
                from .pipeline.fmu import export_vehicle_fmu

                path = export_vehicle_fmu(study, out, initial_speed=0.0 if initial_speed is None else initial_speed,
                                          initial_speeds=tuple(also_speed or ()))
    except SurrosimError as exc:
        _fail(exc)
    _say(f"wrote {path}")


@app.command()
def realtime(
    scenario: Annotated[str, typer.Option("--scenario", help="Bundled name or scenario file (./NAME for a file named like a bundled one): driver inputs and road; with --model BUILD a version-2 file of its study.")],
    model: Annotated[str, typer.Option("--model", help="'reference', a study directory holding a GSBM, or a build of a study file (surrosim build STUDY.toml --out DIR).")] = "reference",
    fallback: Annotated[bool, typer.Option("--fallback", help="With --model STUDY (the vehicle): run the reference while the inputs are outside the GSBM's training envelope.")] = False,
    hold_steps: Annotated[int, typer.Option("--hold-steps", help="Steps back inside the envelope before the GSBM takes over again (with --fallback).")] = 100,
    duration: Annotated[float | None, typer.Option(help="Seconds to run (default: the scenario's duration).")] = None,
    udp_in: Annotated[str | None, typer.Option("--udp-in", help="HOST:PORT to receive live driver inputs on.")] = None,
    udp_peer: Annotated[str | None, typer.Option("--udp-peer", help="HOST:PORT of the only sender accepted on --udp-in (port 0: any port of HOST); default: the first valid sender, locked.")] = None,
    udp_key_file: Annotated[Path | None, typer.Option("--udp-key-file", help="File holding the shared key: accept only HMAC-SHA256-signed input packets (default: $SURROSIM_UDP_KEY if set, else unsigned).")] = None,
    udp_window: Annotated[int, typer.Option("--udp-window", help="Sequence numbers ahead of the last accepted input packet that are accepted.")] = 1000,
    udp_resync_after: Annotated[int, typer.Option("--udp-resync-after", help="Consecutive in-order packets from the peer outside the window that resynchronise (a restarted sender).")] = 20,
    udp_out: Annotated[str | None, typer.Option("--udp-out", help="HOST:PORT to publish the state to.")] = None,
    decimation: Annotated[int, typer.Option(help="Publish every N-th step.")] = 1,
    late: Annotated[str, typer.Option(help="Late-step policy: catch_up or skip.")] = "catch_up",
    out: Annotated[Path | None, typer.Option("--out", help="Directory for report.json and the recording.")] = None,
) -> None:
    """Pace a model to wall-clock at its step (1 kHz), driven by a scenario or live over UDP.

    On a build of a study file (--model BUILD): its GSBM at the study's realtime.dt from the build's initial state, --scenario a version-2 file, --udp-in checked against the study's input ranges; --fallback is the bundled vehicle's only.
    """
    from rich.live import Live
    from rich.markup import escape

    from .realtime import (
        ArrayInput,
        UdpInputSource,
        UdpStatePublisher,
        input_ranges,
        load_key,
        parse_address,
        run_realtime,
    )
    from .vehicle import VehicleModel, get_scenario

    try:
        if late not in ("catch_up", "skip"):
            raise SurrosimError(f"--late {late!r}: expected 'catch_up' or 'skip'.")
        if not udp_in and (udp_peer is not None or udp_key_file is not None):
            raise SurrosimError(f"{'--udp-peer' if udp_peer is not None else '--udp-key-file'} needs --udp-in (the address live inputs arrive on).")
        peer = parse_address(udp_peer, who="--udp-peer") if udp_peer is not None else None
        key = load_key(udp_key_file) if udp_in else None
        _check_out_dir("--out", out)
        if _is_build(model):
            from .study import realtime_setup

            setup = realtime_setup(model, scenario, fallback=fallback)
            m, run_for = setup.model, setup.duration
            for note in setup.notes:
                _warn(note)
            if udp_in:   # the study's input ranges; a live source holds the rest values until its first packet
                source = UdpInputSource(udp_in, m.input_names, ranges=setup.ranges, initial=setup.rest, peer=peer,
                                        key=key, window=udp_window, resync_after=udp_resync_after)
            else:
                source = ArrayInput(setup.inputs)
        else:
            _refuse_study_scenario(scenario, model)
            sc = get_scenario(scenario)
            run_for = sc.duration
            if model == "reference":
                if fallback:
                    raise SurrosimError("--fallback needs --model STUDY (a GSBM to guard with the reference).")
                m = VehicleModel(sc.road, initial_speed=sc.initial_speed)
            else:
                from .pipeline.handover import guarded_vehicle

                if not Path(model).is_dir():
                    raise SurrosimError(f"--model {model!r}: expected 'reference' or a study directory (from surrosim build).")
                m = guarded_vehicle(model, sc.road, fallback=fallback, hold_steps=hold_steps, initial_speed=sc.initial_speed)
            if udp_in:
                # physical limits from the reference's ports; leaving the GSBM's envelope is the guard's business
                source = UdpInputSource(udp_in, m.input_names, ranges=input_ranges(VehicleModel(sc.road)), peer=peer,
                                        key=key, window=udp_window, resync_after=udp_resync_after)
            else:
                source = ArrayInput(sc.driver_inputs(m.dt))
        pub = UdpStatePublisher(udp_out, m.output_names, dt=m.dt, decimation=decimation) if udp_out else None
        with Live(console=err, refresh_per_second=4) as live:
            def show(s) -> None:
                live.update(f"t = {s.sim_s:7.2f} s  steps {s.steps}  misses {s.misses}  "
                            f"lateness p99 {s.lateness_us['p99']:.0f} µs  compute p99 {s.compute_us['p99']:.0f} µs  "
                            f"RTF {s.real_time_factor:.3f}" + ("  FALLBACK" if getattr(m, "in_fallback", False) else "")
                            + (f"  peer {escape(s.input_peer or 'none yet')}  dropped {s.input_packets['dropped']}"
                               if s.input_packets is not None else ""))

            result = run_realtime(m, source, publisher=pub, duration=duration or run_for, late=late, on_status=show)
        if out is not None:
            from ._lock import file_lock

            with file_lock(out, "realtime"):
                result.write(out)
    except SurrosimError as exc:
        _fail(exc)
    console.print_json(to_json_text(result.report.to_dict()))
    bad = result.report.non_finite
    if bad and bad["steps"]:
        _fail(SurrosimError(f"realtime: the model's outputs went non-finite on {bad['steps']} steps, first "
                            f"{bad['first_output']!r} at t = {bad['time']:g} s (step {bad['first_step']}); "
                            "the run is not valid."))


@app.command()
def analyze(
    dsm: Annotated[Path | None, typer.Option("--dsm", help="Analyse a DSM JSON file instead of the bundled vehicle.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of text.")] = False,
    figures: Annotated[Path | None, typer.Option("--figures", help="Write the DSM figures (PNG) into this folder.")] = None,
    tear_below: Annotated[float | None, typer.Option("--tear-below", help="Tear every state-carried coupling whose lag error (max |PRE|, %) is below EPS.")] = None,
    threshold: Annotated[float | None, typer.Option(help="Largest lag error (max |PRE|, %) a declared tear may have.")] = None,
    untearable: Annotated[list[str] | None, typer.Option("--untearable", help="CONSUMER.PORT declared tearable but to be solved; repeatable.")] = None,
    no_sensitivity: Annotated[bool, typer.Option("--no-sensitivity", help="Skip the SALib sensitivity (faster).")] = False,
) -> None:
    """DSM and decomposition: of the bundled vehicle (measured couplings) or of a DSM JSON file.

    Convention: rows are receivers, columns are providers; a mark (i, j) means an output of j is
    an input of i; marks above the diagonal are feedback.
    """
    try:
        if dsm is not None:
            from .decompose import DSM, decompose, write_figures

            dec = decompose(DSM.from_json(dsm))
            res = dec.to_dict()
            if figures is not None:
                write_figures(dec, figures)
            if as_json:  # one key a line, values compact: Rich's print_json took 55 s on 1000 elements
                typer.echo("{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in res.items()) + "\n}")
            else:
                _say(f"order: {res['order']}\nblocks: {res['blocks']}\nfeedback marks: {res['feedback_marks']}")
            return
        from .pipeline.analyze import analyze_vehicle

        bad = [u for u in (untearable or []) if u.count(".") != 1]
        if bad:
            raise SurrosimError(f"--untearable {bad[0]!r}: expected CONSUMER.PORT, e.g. powertrain.wheel_speed.")
        with _progress("analyze") as progress:
            res = analyze_vehicle(tear=tear_below if tear_below is not None else "declared", threshold=threshold,
                                  untearable=tuple(tuple(u.split(".")) for u in (untearable or [])),
                                  sensitivity=not no_sensitivity, progress=progress)
        if figures is not None:
            res.write_figures(figures)
    except SurrosimError as exc:
        _fail(exc)
    if as_json:
        console.print_json(json.dumps(res.to_dict()))
    else:
        typer.echo(res.to_text())  # plain: the DSM matrices must not be re-wrapped


@app.command()
def sample(
    out: Annotated[Path, typer.Option("--out", help="Study directory (dataset/, scenarios/, training/, summary.json).")] = Path("runs/vehicle"),
    seed: Annotated[int, typer.Option(help="Seed of the training campaign (never a validation seed).")] = 1,
    dt: Annotated[list[float] | None, typer.Option("--dt", help="Macro step(s) in s; repeatable (paper: 0.1, 0.01, 0.001).")] = None,
    workers: Annotated[int | None, typer.Option(help="Local worker processes (default: CPU count).")] = None,
    scheduler: Annotated[str | None, typer.Option("--scheduler", help=_SCHEDULER_HELP)] = None,
    quick: Annotated[bool, typer.Option("--quick", help="A handful of short scenarios (CI, first tries).")] = False,
) -> None:
    """Sample the reference vehicle over the training campaign; one training set per submodel."""
    from .pipeline.analyze import analyze_vehicle
    from .pipeline.sample import sample_vehicle

    try:
        _check_cluster(scheduler, None)
        with _progress("analyze") as progress:
            dec = analyze_vehicle(sensitivity=False, progress=progress).decomposition
        with _progress("sample") as progress:
            res = sample_vehicle(out, decomposition=dec, dt_list=tuple(dt or (0.001,)), workers=workers,
                                 scheduler=scheduler, seed=seed, quick=quick,
                                 progress=lambda done, total: progress(done, total, "scenario tasks"))
        fig = res.write_summary_figure(res.root / "coverage.png")
    except SurrosimError as exc:
        _fail(exc)
    t = Table(title=escape(f"sampled into {res.root}"))
    t.add_column("submodel")
    t.add_column("rows", justify="right")
    for name, rows in res.summary.get("rows_per_submodel", {}).items():
        t.add_row(escape(name), str(rows))
    console.print(t)
    _say(f"{len(res.scenario_files)} scenarios; coverage of the Table 2 ranges in {fig}")


@app.command()
def fit(
    study: Annotated[Path, typer.Argument(help="Study directory written by `surrosim sample` (reads training/).")] = Path("runs/vehicle"),
    family: Annotated[list[str] | None, typer.Option("--family", help="Polynomial, Kriging, RBF, MARS or ANN; repeatable (default: all five).")] = None,
    trials: Annotated[int | None, typer.Option(help="Optuna trials per family and submodel.")] = None,
    timeout: Annotated[float | None, typer.Option(help="Seconds per family's hyperparameter study.")] = None,
    latency_budget: Annotated[float | None, typer.Option("--latency-budget", help="Largest median single-step latency (µs).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of folds and hyperparameter search.")] = 0,
    quick: Annotated[bool, typer.Option("--quick", help="CI budget: a linear polynomial, one trial, two folds.")] = False,
    scheduler: Annotated[str | None, typer.Option("--scheduler", help=_SCHEDULER_HELP)] = None,
    optuna_storage: Annotated[str | None, typer.Option("--optuna-storage", help=_STORAGE_HELP)] = None,
) -> None:
    """Fit and select one free-run step map per submodel (grouped CV by scenario, Optuna)."""
    from .pipeline.fit import fit_vehicle

    try:
        _check_cluster(scheduler, optuna_storage)
        with _progress("fit") as progress:
            res = fit_vehicle(study, families=family or None, n_trials=trials, timeout=timeout,
                              latency_budget_us=latency_budget, seed=seed, quick=quick, progress=progress,
                              scheduler=scheduler, optuna_storage=optuna_storage)
    except SurrosimError as exc:
        _fail(exc)
    t = Table(title=escape(f"fitted into {res.root / 'models'}"))
    for c in ("submodel", "family", "free-run score", "latency µs (median)", "status"):
        t.add_column(c)
    for name, entry in res.report.get("submodels", {}).items():
        ch = entry.get("chosen", {}) if isinstance(entry, dict) else {}
        t.add_row(escape(name), escape(str(ch.get("family", "?"))), f"{ch.get('score', float('nan')):.4g}",
                  f"{ch.get('latency_median_us', float('nan')):.1f}", "reused" if name in res.skipped else "fitted")
    console.print(t)
    _say(f"report: {res.root / 'fit.json'}")


if __name__ == "__main__":
    app()
