"""Start values as campaign dimensions: ``[start.<instance>.<variable>]`` drawn per run, set before initialization.

A study's ``starts`` (:class:`~surrosim.study.spec.StartSpec`) are start values of variables a
subsystem keeps itself (an FMU's states, OpenModelica's locals with ``initial="exact"``). Each
training run draws one value of each in its range, by one space-filling design over them
(``campaign.design``, seeded by the run's campaign seed), kept in the run's ``meta["start"]``;
:func:`simulate_run` sets them through ``SystemModel.reset(start=...)`` before the run. Runs
with no start values start from the FMU's own.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..sampling import Scenario, design
from .spec import Study

__all__ = ["START_SEED_KEY", "start_values", "with_starts", "simulate_run"]

#: Mixed into a campaign seed for its start-value design (apart from the signals' seeds).
START_SEED_KEY = 0x57A27


def start_values(study: Study, n: int, seed: int) -> list[dict[str, float]]:
    """``n`` draws of the study's start values, one space-filling design (``campaign.design``) seeded by ``seed``.

    Empty dicts when the study declares none.
    """
    if not study.starts:
        return [{} for _ in range(n)]
    ss = np.random.SeedSequence([int(seed), START_SEED_KEY])
    s = int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))
    ranges = [(st.low, st.high) for st in study.starts]   # by position: the names are not identifiers
    pts = design(ranges, n, method=study.campaign.design, seed=s).points
    return [{st.name: float(np.clip(pts[i, j], st.low, st.high)) for j, st in enumerate(study.starts)}
            for i in range(n)]


def with_starts(study: Study, runs: Sequence[Scenario], seed: int) -> list[Scenario]:
    """``runs`` with their start values (:func:`start_values` of ``seed``) in ``meta["start"]``."""
    if not study.starts:
        return list(runs)
    values = start_values(study, len(runs), seed)
    return [dataclasses.replace(r, meta={**r.meta, "start": v}) for r, v in zip(runs, values, strict=True)]


def simulate_run(model: Any, scenario: Scenario) -> Any:
    """One run of a study's reference: reset with the first inputs and the run's start values, then simulate.

    Module-level, for :func:`surrosim.sampling.sample_runs` (``simulate=``).
    """
    start: Mapping[str, float] | None = scenario.meta.get("start") or None
    u0 = scenario.inputs[0] if scenario.inputs.shape[1] else None
    model.reset(u0=u0, x0=scenario.x0, start=start)
    return model.simulate(scenario.inputs)
