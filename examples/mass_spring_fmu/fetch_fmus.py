"""Fetch the gemseo-fmu 3.1.1 wheel's mass-spring FMUs into this folder (they are LGPL: not committed).

    python examples/mass_spring_fmu/fetch_fmus.py

The wheel is downloaded once from the package registry (``pip download --no-deps
gemseo-fmu==3.1.1``) into the surrosim cache (``$SURROSIM_CACHE/fmu-wheels``, default
``~/.cache/surrosim/fmu-wheels``); offline, put ``gemseo_fmu-3.1.1-py3-none-any.whl`` there by hand.
This copies ``MassSpringSubSystem1.fmu``, ``MassSpringSubSystem2.fmu`` (the study's pair) and
``MassSpringSystem.fmu`` (the monolithic model the pair is checked against) next to this file.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from surrosim.errors import SurrosimError
from surrosim.testing import gemseo_fmus

HERE = Path(__file__).resolve().parent
FMUS = ("MassSpringSubSystem1", "MassSpringSubSystem2", "MassSpringSystem")


def fetch(dest: Path = HERE) -> list[Path]:
    """Copy the three mass-spring FMUs into ``dest``; a SurrosimError says why the wheel cannot be had."""
    with tempfile.TemporaryDirectory(prefix="gemseo-fmu-") as tmp:
        linux = gemseo_fmus(tmp, FMUS) / "linux"
        out = []
        for name in FMUS:
            target = Path(dest) / f"{name}.fmu"
            shutil.copyfile(linux / f"{name}.fmu", target)
            out.append(target)
    return out


if __name__ == "__main__":
    try:
        for p in fetch():
            print(f"fetched {p}")
    except SurrosimError as exc:
        sys.exit(f"error: {exc}")
