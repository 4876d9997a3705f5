"""Fuzz corpus of hostile input files, built in code: each ends in a clear error or a correct result.

Never a traceback, a hang, or a non-finite result accepted: the loaders raise a SurrosimError
naming the file, or return a valid object; the CLI exits 2 with one ``error:`` line naming
the file, or 0. Random cases use fixed seeds, so a failure reproduces.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from typer.testing import CliRunner

from surrosim._jsonio import MAX_DEPTH
from surrosim._safeio import load_arrays, save_arrays
from surrosim.cli import app
from surrosim.decompose import DSM
from surrosim.errors import SurrosimError
from surrosim.testing import make_fifo
from surrosim.vehicle.scenario import Scenario, load_driver_csv, load_scenario

SEED = 16
SCENARIO = {"format": "surrosim-scenario", "version": 1, "name": "fuzz", "duration": 2.0,
            "initial": {"speed": 3.0},
            "driver": {"time": [0.0, 1.0, 1.0, 2.0], "throttle": [10.0, 10.0, 0.0, 0.0],
                       "brake_torque": [0.0, 0.0, 50.0, 50.0], "steering_wheel_angle_deg": [0.0, 5.0, 5.0, 0.0]},
            "road": {"distance": [0.0, 10.0, 20.0], "grade_deg": [0.0, 2.0, 2.0], "friction": [1.0, 0.9, 0.9]}}
DSM_DOC = {"elements": ["A", "B", "C"], "edges": [["A", "B"], ["B", "A", 0.4], ["B", "C"]]}
CSV = b"time,throttle,brake_torque\n0,10,0\n1,10,0\n1,0,50\n2,0,50\n"


def _corpus(valid: bytes) -> list[tuple[str, bytes]]:
    """Hostile variants of one valid file: encodings, binary, structure attacks, mutations."""
    rng = np.random.default_rng(SEED)
    text = valid.decode("utf-8")
    cases = [
        ("valid", valid),
        ("utf8-bom", b"\xef\xbb\xbf" + valid),
        ("utf16", text.encode("utf-16")),
        ("utf16-no-bom", text.encode("utf-16-le")),
        ("utf32", text.encode("utf-32")),
        ("latin1", text.replace('"', '"\u00e9', 1).encode("latin-1")),
        ("empty", b""),
        ("whitespace", b" \n\t "),
        ("null", b"null"),
        ("list", b"[]"),
        ("string", b'"[/x]"'),
        ("nan", b"NaN"),
        ("deep-list", b"[" * 100_000 + b"]" * 100_000),
        ("deep-object", b'{"a":' * 50_000 + b"1" + b"}" * 50_000),
        ("just-deep", b"[" * (MAX_DEPTH + 1) + b"]" * (MAX_DEPTH + 1)),
        ("big-int", b'{"version": ' + b"9" * 400 + b"}"),
        ("huge-int", b"-" + b"1" * 5000),
        ("big-float", b'{"version": 1e999}'),
        ("dup-key", b'{"format": 1, "format": 2}'),
        ("markup-key", b'{"[/x]": "[bold]", "[red]": 1}'),
    ]
    cases += [(f"random-{k}", rng.bytes(int(n))) for k, n in enumerate(rng.integers(1, 4000, size=12))]
    cases += [(f"truncated-{n}", valid[:n]) for n in rng.integers(1, len(valid), size=12)]
    for k in range(60):
        b = bytearray(valid)
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(len(b)))] = int(rng.choice(list(b'0123456789-+.eE[]{}",:tfn \x00\xff')))
        cases.append((f"mutated-{k}", bytes(b)))
    return cases


SCENARIO_CASES = _corpus(json.dumps(SCENARIO).encode())
DSM_CASES = _corpus(json.dumps(DSM_DOC).encode())
CSV_CASES = _corpus(CSV)


def _write(tmp_path, name: str, content: bytes):
    p = tmp_path / f"{name}.in"
    p.write_bytes(content)
    return p


def _clear_or_valid(load, path, check_valid) -> None:
    try:
        result = load(path)
    except SurrosimError as exc:
        msg = str(exc)
        assert str(path) in msg and "\n" not in msg, msg
        return
    check_valid(result)


def _valid_scenario(sc: Scenario) -> None:
    assert isinstance(sc, Scenario) and 0 < sc.duration and np.isfinite(sc.duration)
    for a in (sc.time, sc.throttle, sc.brake_torque, sc.steering_wheel_angle_deg):
        assert np.all(np.isfinite(a))


@pytest.mark.parametrize("name, content", SCENARIO_CASES, ids=[c[0] for c in SCENARIO_CASES])
def test_scenario_loader(tmp_path, name, content):
    _clear_or_valid(load_scenario, _write(tmp_path, name, content), _valid_scenario)


@pytest.mark.parametrize("name, content", CSV_CASES, ids=[c[0] for c in CSV_CASES])
def test_driver_csv_loader(tmp_path, name, content):
    _clear_or_valid(load_driver_csv, _write(tmp_path, name, content), _valid_scenario)


@pytest.mark.parametrize("name, content", DSM_CASES, ids=[c[0] for c in DSM_CASES])
def test_dsm_loader(tmp_path, name, content):
    _clear_or_valid(DSM.from_json, _write(tmp_path, name, content), lambda d: isinstance(d, DSM) and d.elements)


@pytest.mark.parametrize("header", [b'{"format": "surrosim-arrays", "version": true}',
                                    b"[" * 100_000, b'{"format": "a", "format": "surrosim-arrays"}',
                                    b'{"version": ' + b"7" * 400 + b"}", b"\xff\xfe{\x00}\x00"])
def test_model_file_with_a_hostile_header(tmp_path, header):
    good = save_arrays(tmp_path / "good.npz", "k", {"a": 1}, {"x": np.zeros(2)})
    assert load_arrays(good, "k")[0] == {"a": 1}
    p = tmp_path / "bad.npz"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("__header__.json", header)
    p.write_bytes(buf.getvalue())
    with pytest.raises(SurrosimError, match="bad.npz"):
        load_arrays(p)


def test_special_files_are_refused_without_opening_them(tmp_path):
    fifo = tmp_path / "pipe"
    make_fifo(fifo)
    for load in (load_scenario, load_driver_csv, DSM.from_json):
        for path in (fifo, tmp_path):
            with pytest.raises(SurrosimError, match="FIFO|directory"):
                load(path)


# ------------------------------------------------------------------------- through the CLI
runner = CliRunner()
_CLI_CASES = [c for c in SCENARIO_CASES if not c[0].startswith(("mutated", "truncated", "random"))]


def _clear_exit(r, path) -> None:
    assert "Traceback" not in r.output and r.exit_code in (0, 2), r.output
    if r.exit_code == 2:
        lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
        assert len(lines) == 1 and str(path) in lines[0], r.output


@pytest.mark.parametrize("name, content", _CLI_CASES, ids=[c[0] for c in _CLI_CASES])
def test_cli_scenarios_check_and_analyze_dsm(tmp_path, name, content):
    p = _write(tmp_path, name, content)
    r = runner.invoke(app, ["scenarios", "--check", str(p)])
    _clear_exit(r, p)
    assert (r.exit_code == 0) == (name in ("valid", "utf8-bom")), r.output
    _clear_exit(runner.invoke(app, ["analyze", "--dsm", str(p), "--json"]), p)


def test_cli_refuses_a_fifo_and_a_directory(tmp_path):
    fifo = tmp_path / "pipe.json"
    make_fifo(fifo)
    for args in (["scenarios", "--check"], ["analyze", "--dsm"]):
        for path in (fifo, tmp_path):
            _clear_exit(r := runner.invoke(app, [*args, str(path)]), path)
            assert r.exit_code == 2
