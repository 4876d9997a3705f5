"""Shared fixtures: the toy study (toy/), and one quick build of it for the whole session."""

from __future__ import annotations

from pathlib import Path

import pytest

TOY = Path(__file__).parent / "toy"


@pytest.fixture(scope="session")
def toy_file() -> Path:
    return TOY / "study.toml"


@pytest.fixture(scope="session")
def toy_build(tmp_path_factory, toy_file):
    """One quick build of the toy study (about 30 s), shared by the engine and CLI tests."""
    from surrosim.study import Study, build_study

    root = tmp_path_factory.mktemp("toy-build")
    res = build_study(Study.from_toml(toy_file), root, quick=True, workers=1)
    return res


@pytest.fixture(scope="session")
def gemseo_linux(tmp_path_factory) -> Path:
    """The gemseo-fmu 3.1.1 wheel's linux FMUs (LGPL, downloaded into the cache, never committed)."""
    from surrosim.errors import SurrosimError
    from surrosim.testing import gemseo_fmus

    try:
        return gemseo_fmus(tmp_path_factory.mktemp("gemseo"), ("MassSpringSubSystem1", "MassSpringSubSystem2",
                                                              "MassSpringSystem", "FMU3Model", "Mass_Damper")) / "linux"
    except SurrosimError as exc:
        pytest.fail(f"the FMU study tests need {exc}")
