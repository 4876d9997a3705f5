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
