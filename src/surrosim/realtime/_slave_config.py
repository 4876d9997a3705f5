"""What both FMU slaves read first: their JSON description in ``resources``, checked.

Imported by the slave scripts surrosim copies into its FMUs (:mod:`surrosim.realtime._fmu_slave`,
:mod:`surrosim.realtime._subsystem_slave`), which run in the importer's Python with surrosim
installed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import surrosim

__all__ = ["read_slave_config", "version_note"]


def read_slave_config(resources: str | Path, file: str, kind: str, version: int, who: str) -> dict[str, Any]:
    """``resources/file`` as a dict of ``kind`` and ``format_version`` ``version``, or a RuntimeError
    (pythonfmu turns it into the FMU's failed instantiation) saying what is wrong."""
    path = Path(resources) / file
    try:
        cfg = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"{who}: cannot read {file} ({exc}); the FMU is incomplete.") from exc
    if not isinstance(cfg, dict) or cfg.get("kind") != kind or cfg.get("format_version") != version:
        got = (cfg.get("kind"), cfg.get("format_version")) if isinstance(cfg, dict) else (None, None)
        raise RuntimeError(f"{who}: {file} is of kind {got[0]!r} version {got[1]!r}, expected {kind!r} "
                           f"version {version}.")
    return cfg


def version_note(cfg: dict[str, Any], consequence: str = "") -> str | None:
    """A warning when the FMU was exported by another surrosim version than the one running it."""
    if cfg["surrosim_version"] == surrosim.__version__:
        return None
    return f"exported with surrosim {cfg['surrosim_version']}, running with {surrosim.__version__}{consequence}."
