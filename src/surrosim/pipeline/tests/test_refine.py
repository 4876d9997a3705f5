"""The refinement loop's bookkeeping: a round that makes things worse is undone, files and all."""

from __future__ import annotations

import json
from types import SimpleNamespace

from surrosim.pipeline import refine

OUTPUTS = ("longitudinal_velocity", "lateral_acceleration", "yaw_rate", "bounce", "roll", "pitch")


def _pre(**worst):
    pre = {o: {"mean_abs_pre": 1.0, "max_abs_pre": 5.0} for o in OUTPUTS}
    for o, (mean, mx) in worst.items():
        pre[o] = {"mean_abs_pre": mean, "max_abs_pre": mx}
    return pre


def test_a_round_that_raises_the_excess_is_reverted_and_its_output_exhausted(tmp_path, monkeypatch):
    models = tmp_path / "models"
    models.mkdir()
    (models / "submodel_2.npz").write_bytes(b"round 0 map")
    (tmp_path / "fit.json").write_text("{}")

    def fake_fit(root, *, configs, **kw):   # the widened map refits differently and adds a file
        widened = any(m.get("widened") for cfg in configs.values() for m in cfg["maps"])
        (models / "submodel_2.npz").write_bytes(b"widened map" if widened else b"round 0 map")
        if widened:
            (models / "submodel_2+9.npz").write_bytes(b"new")
        (tmp_path / "fit.json").write_text(json.dumps({"widened": widened}))

    def fake_eval(root, scenarios):   # the widened map doubles the vx error but fixes ay
        if (models / "submodel_2.npz").read_bytes() == b"widened map":
            return {"pre": _pre(longitudinal_velocity=(7.0, 95.0)), "per_scenario": {}}
        return {"pre": _pre(longitudinal_velocity=(7.0, 44.0), lateral_acceleration=(2.0, 25.0)), "per_scenario": {}}

    def fake_action(configs, fit_doc, output):
        if output != "longitudinal_velocity":
            return None
        m = configs["handling|tire|vertical_load"]["maps"][0]
        if m.get("widened"):
            return None
        m["widened"] = True
        return "submodel_2 map 0: widened"

    monkeypatch.setattr(refine, "fit_vehicle", fake_fit)
    monkeypatch.setattr(refine, "assemble_vehicle", lambda root: None)
    monkeypatch.setattr(refine, "evaluate_free_run", fake_eval)
    monkeypatch.setattr(refine, "gsbm_step_us", lambda root: (3.0, 20.0))
    monkeypatch.setattr(refine, "load_gsbm", lambda path: SimpleNamespace(stages=[0] * 8))
    monkeypatch.setattr(refine, "_fit_doc", lambda root: {})
    monkeypatch.setattr(refine, "_action", fake_action)
    state = refine.refine_vehicle(tmp_path, scenarios=[], max_rounds=3, revert_worse=True)
    rows = state["rows"]
    assert [r["round"] for r in rows] == [0, 1]
    assert rows[1]["reverted"] and "reverted: total excess over acceptance 1.45 -> 3.75" in rows[1]["action"]
    assert rows[1]["target"] == "longitudinal_velocity"
    # the round-0 maps and fit.json are back, the file the reverted round added is gone
    assert (models / "submodel_2.npz").read_bytes() == b"round 0 map"
    assert not (models / "submodel_2+9.npz").exists() and json.loads((tmp_path / "fit.json").read_text()) == {"widened": False}
    assert not state["configs"]["handling|tire|vertical_load"]["maps"][0].get("widened")
    assert "longitudinal_velocity" in state["exhausted"] and not state["accepted"]
    assert state["stopped"].startswith("no refinement action left")
    assert not (tmp_path / ".refine-backup").exists()


def test_without_revert_worse_the_round_is_kept(tmp_path, monkeypatch):
    models = tmp_path / "models"
    models.mkdir()
    (tmp_path / "fit.json").write_text("{}")
    calls = []
    monkeypatch.setattr(refine, "fit_vehicle", lambda root, *, configs, **kw: calls.append(1))
    monkeypatch.setattr(refine, "assemble_vehicle", lambda root: None)
    worse = iter([_pre(longitudinal_velocity=(7.0, 44.0)), _pre(longitudinal_velocity=(7.0, 95.0))])
    monkeypatch.setattr(refine, "evaluate_free_run", lambda root, sc: {"pre": next(worse), "per_scenario": {}})
    monkeypatch.setattr(refine, "gsbm_step_us", lambda root: (3.0, 20.0))
    monkeypatch.setattr(refine, "load_gsbm", lambda path: SimpleNamespace(stages=[0] * 8))
    monkeypatch.setattr(refine, "_fit_doc", lambda root: {})
    acts = iter(["widened", None])
    monkeypatch.setattr(refine, "_action", lambda configs, doc, o: next(acts, None))
    state = refine.refine_vehicle(tmp_path, scenarios=[], max_rounds=3, revert_worse=False)
    assert [r["round"] for r in state["rows"]] == [0, 1] and not state["rows"][1].get("reverted")
    assert state["rows"][1]["pre"]["longitudinal_velocity"]["max_abs_pre"] == 95.0 and len(calls) == 2
