"""Tests of the study report: self-contained HTML, embedded figures, sections not run, the metrics file."""

from __future__ import annotations

import base64
import json
import re

import pytest

from surrosim.errors import ValidationError
from surrosim.pipeline.report import (
    REPORT_FILE,
    SECTIONS,
    read_metrics,
    write_metrics_section,
    write_report,
)
from surrosim.pipeline.validate import validate_study

pytestmark = pytest.mark.slow


def _not_run(text):
    return set(re.search(r"Sections not run: ([^<]*)\.</p>", text).group(1).split(", "))


def test_an_empty_study_lists_every_section_as_not_run(tmp_path):
    path = write_report(tmp_path)
    assert path == tmp_path / REPORT_FILE
    assert _not_run(path.read_text()) == set(SECTIONS)


def test_the_report_embeds_the_validation_figures_and_table_3(quick_study, tmp_path):
    validate_study(quick_study, out_dir=tmp_path, scenarios=("bump",), lane_change=False, free_run_seconds=0)
    write_metrics_section(tmp_path, "refinement", {"rows": [
        {"round": 0, "n_surrogates": 3, "step_us": 12.5, "pre": {"roll": {"mean_abs_pre": 41.0, "max_abs_pre": 98.25}}}]})
    text = write_report(tmp_path).read_text()
    assert _not_run(text) == {"analysis", "bench"}
    png = (tmp_path / "validation" / "bump.png").read_bytes()
    assert base64.b64encode(png).decode() in text
    assert re.findall(r'src="([^"]*)"', text) and all(s.startswith("data:image/png;base64,")
                                                       for s in re.findall(r'src="([^"]*)"', text))
    assert "98.2" in text and "12.5" in text  # the Table 3 row
    assert "bump" in text


def test_metrics_sections_are_merged_and_stored_as_strict_json(tmp_path):
    write_metrics_section(tmp_path, "bench", {"speedup": float("inf")})
    write_metrics_section(tmp_path, "validation", {"accepted": True})
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc == {"bench": {"speedup": None}, "validation": {"accepted": True}} == read_metrics(tmp_path)
    (tmp_path / "metrics.json").write_text("[1, 2]")
    with pytest.raises(ValidationError, match="JSON object"):
        write_report(tmp_path)


def test_read_metrics_refuses_a_corrupt_file_by_name(tmp_path):
    (tmp_path / "metrics.json").write_text('{"bench": 1, "bench": 2}')
    with pytest.raises(ValidationError, match=r"metrics file '.*metrics\.json': duplicate key 'bench'"):
        read_metrics(tmp_path)
    (tmp_path / "metrics.json").write_bytes(b"\xff\xfe{\x00}\x00")
    with pytest.raises(ValidationError, match="UTF-16"):
        read_metrics(tmp_path)


def test_refinement_refuses_a_corrupt_fit_report_by_name(tmp_path):
    from surrosim.errors import ModelFileError
    from surrosim.pipeline.refine import _fit_doc

    (tmp_path / "fit.json").write_text('{"format": 1,')
    with pytest.raises(ModelFileError, match=r"fit report '.*fit\.json': not valid JSON"):
        _fit_doc(tmp_path)
    (tmp_path / "fit.json").write_text("[]")
    with pytest.raises(ModelFileError, match="expected an object"):
        _fit_doc(tmp_path)
