"""Shared fixtures of the pipeline tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def quick_study(tmp_path_factory):
    """A quick study (sampled, fitted with linear maps, assembled) for tests; treat it as read-only.

    Built once per test session. Tests that write (figures, metrics) give ``out_dir`` elsewhere.
    """
    from surrosim.pipeline.assemble import assemble_vehicle
    from surrosim.pipeline.fit import fit_vehicle
    from surrosim.pipeline.sample import sample_vehicle

    root = tmp_path_factory.mktemp("quick_study")
    sample_vehicle(root, quick=True, workers=1)
    fit_vehicle(root, quick=True)
    assemble_vehicle(root)
    return root
