"""DSM: derived from a System's wiring, read from JSON, bad files refused, matrix convention."""

import json

import numpy as np
import pytest

from surrosim.decompose import DSM, feedback_marks
from surrosim.errors import ValidationError
from surrosim.testing import make_fifo

from .synthetic import synthetic_system


def test_from_system_keeps_ports_directness_and_state_carriage():
    dsm = DSM.from_system(synthetic_system())
    assert dsm.elements == ("ride", "body", "source", "contact", "link")
    m = dsm.mark("link", "body")
    assert m.ports == ("body_speed",)
    (lk,) = m.links
    assert lk.direct and lk.state_carried and lk.tearable.startswith("a state of body")
    load = dsm.mark("source", "link").links[0]
    assert (load.port, load.direct, load.state_carried, load.tearable) == ("load", False, False, None)
    assert dsm.mark("contact", "link").ports == ("push",)
    assert dsm.mark("body", "ride") is None  # ride feeds nothing


def test_matrix_rows_are_receivers_and_feedback_is_above_the_diagonal():
    dsm = DSM.from_json({"elements": ["A", "B", "C"], "edges": [["A", "B"], ["C", "A", 0.4]]})
    M = dsm.to_matrix()
    assert M[1, 0] == 1 and M[0, 2] == 1 and M.sum() == 2  # B reads A; A reads C
    assert feedback_marks(dsm, ["A", "B", "C"]) == 1
    assert feedback_marks(dsm, ["C", "A", "B"]) == 0
    S = dsm.to_matrix(["C", "A", "B"], strength="given")
    assert S[1, 0] == pytest.approx(0.4) and np.isnan(S[2, 1])


def test_from_json_file(tmp_path):
    p = tmp_path / "d.json"
    p.write_text(json.dumps({"elements": ["x", "y"], "edges": [["x", "y"], ["y", "x", 2]]}))
    dsm = DSM.from_json(p)
    assert dsm.elements == ("x", "y") and dsm.mark("x", "y").strength == 2.0


@pytest.mark.parametrize("data, needle", [
    ({"elements": ["A", "B"], "edges": [["A", "Z"]]}, "unknown element 'Z'"),
    ({"elements": ["A", "B"], "edges": [["A", "A"]]}, "self-loop"),
    ({"elements": ["A", "A"], "edges": []}, "more than once"),
    ({"elements": ["A", "B"], "edges": [["A", 3]]}, "edge 0"),
    ({"elements": ["A", "B"], "edges": [["A", "B", "strong"]]}, "strength 'strong'"),
    ({"elements": ["A", "B"], "edges": [["A", "B"], ["A", "B"]]}, "given more than once"),
    ({"elements": "AB", "edges": []}, "'elements'"),
    ([1, 2], "expected an object"),
])
def test_bad_files_are_refused_with_a_clear_message(data, needle):
    with pytest.raises(ValidationError, match="DSM file") as e:
        DSM.from_json(data)
    assert needle in str(e.value)


def test_every_problem_is_reported_at_once(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"elements": ["A", "A", "B"], "edges": [["A", "Q"], ["B", "B"]]}))
    with pytest.raises(ValidationError) as e:
        DSM.from_json(p)
    msg = str(e.value)
    assert "bad.json" in msg and "'Q'" in msg and "self-loop" in msg and "more than once" in msg


def test_not_json_is_refused(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(ValidationError, match="not valid JSON"):
        DSM.from_json(p)


@pytest.mark.parametrize("content, needle", [
    ('{"elements": ["A", "B"], "elements": ["C"], "edges": []}', "duplicate key 'elements'"),
    (json.dumps({"elements": ["A", "B"], "edges": []}).encode("utf-16"), "UTF-16"),
    (b'{"elements": ["A", "\xff"], "edges": []}', "not UTF-8 text"),
    ('{"elements": ["A", "B"], "edges": [["A", "B", ' + "7" * 400 + "]]}", "integer with 400 digits"),
    ('{"elements": ' + "[" * 50_000 + "]" * 50_000 + "}", "nested deeper than"),
], ids=["duplicate-key", "utf16", "latin1", "big-int", "deep"])
def test_hostile_files_are_refused_naming_the_file(tmp_path, content, needle):
    p = tmp_path / "d.json"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ValidationError, match=r"DSM file '.*d\.json'") as e:
        DSM.from_json(p)
    assert needle in str(e.value)


def test_a_directory_or_fifo_as_the_dsm_file_is_refused(tmp_path):
    with pytest.raises(ValidationError, match="is a directory, expected a regular file"):
        DSM.from_json(tmp_path)
    fifo = tmp_path / "d.json"
    make_fifo(fifo)
    with pytest.raises(ValidationError, match="is a FIFO"):
        DSM.from_json(fifo)


def test_a_huge_integer_strength_given_in_code_is_a_clear_problem():
    with pytest.raises(ValidationError, match="must be a finite number"):
        DSM.from_json({"elements": ["A", "B"], "edges": [["A", "B", 10**400]]})
