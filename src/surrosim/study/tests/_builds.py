"""Copies of a finished build for the tests of running it on its own (test_built, test_cli_built)."""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import asdict
from pathlib import Path

from surrosim.study import INITIAL_FILE, Study
from surrosim.study.built import fmu_variables

TOY = Path(__file__).parent / "toy"
RAMPS = TOY / "ramps.json"
#: A start state away from the toy's rest (all zeros), to see it carried into every run.
MOVED = {"position": 0.3, "velocity": -0.4, "spring_force": -25.0, "measured": 0.1}


def copy_build(root: Path, dest: Path, without: tuple[str, ...] = ()) -> Path:
    """What a build needs to run on its own (study record, GSBM, start state), less ``without``."""
    dest.mkdir(parents=True)
    for name in ("study.json", "study.toml", "gsbm.npz", INITIAL_FILE):
        if name not in without:
            shutil.copyfile(root / name, dest / name)
    return dest


def moved_build(root: Path, dest: Path) -> Path:
    """A copy whose recorded start state is :data:`MOVED` (same GSBM, so the record stays valid)."""
    out = copy_build(root, dest)
    doc = json.loads((out / INITIAL_FILE).read_text())
    assert set(doc["state"]) == set(MOVED)
    (out / INITIAL_FILE).write_text(json.dumps({**doc, "state": MOVED}))
    return out


def narrow_build(root: Path, dest: Path, lo: float = -10.0, hi: float = 10.0) -> Path:
    """A copy whose GSBM was trained (its envelope says) on force in [lo, hi] N only."""
    from surrosim.gsbm import GSBM, Envelope, load_gsbm, save_gsbm

    out = copy_build(root, dest)
    g = load_gsbm(out / "gsbm.npz")
    h = save_gsbm(GSBM(g.stages, dt=g.dt, input_names=g.input_names, output_names=g.output_names,
                       envelope=Envelope(g.input_names, [lo], [hi])), out / "gsbm.npz")
    doc = json.loads((out / INITIAL_FILE).read_text())
    (out / INITIAL_FILE).write_text(json.dumps({**doc, "model_hash": h}))
    return out


def edited_build(root: Path, dest: Path, edits: dict[str, str], *, record: bool = True) -> Path:
    """A copy of the toy build made from the toy's study file with ``edits`` (old -> new text, each
    once), written beside ``dest``; the GSBM and its recorded start state stay those of the build.
    ``record``: record the interface an assemble of the edited study file writes (its ports then)."""
    out = copy_build(root, dest)
    text = (TOY / "study.toml").read_text()
    edits = {'path = ["."]': f'path = [{json.dumps(str(TOY))}]',
             'scenarios = ["ramps.json"]': f'scenarios = [{json.dumps(str(RAMPS))}]', **edits}
    for old, new in edits.items():
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    study_file = dest.parent / f"{dest.name}-study.toml"
    study_file.write_text(text)
    (out / "study.toml").write_text(text)
    rec = json.loads((out / "study.json").read_text())
    (out / "study.json").write_text(json.dumps({**rec, "study_file": str(study_file),
                                                "study_sha256": hashlib.sha256(text.encode()).hexdigest()}))
    if record:
        init = json.loads((out / INITIAL_FILE).read_text())
        variables = {c: asdict(v) for c, v in fmu_variables(Study.from_toml(study_file)).items()}
        (out / INITIAL_FILE).write_text(json.dumps({**init, "variables": variables}))
    return out


def rest_build(root: Path, dest: Path, rest: float) -> Path:
    """A copy of the toy build whose study file gives ``force`` the rest value ``rest``; the GSBM
    and its recorded start state stay those of the build (at rest 0), which is what a run of the
    copy starts from whatever the rest. For what the rest value alone decides: the FMU's input
    starts."""
    return edited_build(root, dest, {"[inputs.force]\n": f"[inputs.force]\nrest = {rest!r}\n"})
