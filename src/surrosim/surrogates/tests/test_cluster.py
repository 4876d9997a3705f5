"""Selection beyond one process: folds on a Dask cluster, Optuna trials in a shared storage."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap

import numpy as np
import optuna
import pytest

from surrosim.errors import ValidationError
from surrosim.surrogates import studies
from surrosim.surrogates.polynomial import Polynomial
from surrosim.surrogates.selection import select, select_step_map
from surrosim.surrogates.studies import TrialSeededSampler, check_storage_url, open_storage
from surrosim.testing import CANDIDATE_SCORES, assert_same_candidates

#: Two families (so that their studies run side by side on a cluster), a few trials each.
FAMILIES = ("Polynomial", Polynomial(degree=1))
KW = {"families": FAMILIES, "cv": 2, "n_trials": 3, "seed": 4}
#: Fields of a candidate that do not depend on timing (in one process they are bit-equal).
EXACT = CANDIDATE_SCORES


def runs(n: int = 4, T: int = 240) -> list[tuple[np.ndarray, np.ndarray]]:
    """First-order lag of a saturated step input: a polynomial of degree > 1 fits it better."""
    out = []
    for s in range(n):
        rng = np.random.default_rng(s)
        u = np.repeat(rng.uniform(-1, 1, T // 24 + 1), 24)[:T, None]
        y = np.zeros((T, 1))
        for t in range(1, T):
            y[t] = 0.9 * y[t - 1] + 0.1 * np.tanh(2.0 * u[t - 1])
        out.append((u, y))
    return out


def exact(rep) -> list[tuple]:
    return [tuple(getattr(c, f) for f in EXACT) for c in rep.candidates]


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def local():
    return select_step_map(runs(), **KW)


def test_folds_on_a_cluster_give_the_local_fold_scores_and_choice(cluster, local):
    via = select_step_map(runs(), scheduler=cluster.scheduler_address, **KW)
    assert len(local.candidates) == 2 * KW["n_trials"]
    assert_same_candidates(via.candidates, local.candidates)
    assert [c.family for c in via.chosen] == [c.family for c in local.chosen]
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
               for a, b in zip(via.folds, local.folds, strict=True))
    u, y = runs(1, 300)[0]
    np.testing.assert_array_equal(via.models[0].simulate(u, y[:1]), local.models[0].simulate(u, y[:1]))
    assert all(c.latency_median_us > 0 for c in via.candidates)   # measured by the workers


def test_static_selection_on_a_cluster_equals_the_local_one(cluster):
    X = np.random.default_rng(0).uniform(-1, 1, (90, 2))
    y = np.c_[np.sin(2 * X[:, 0]) + X[:, 1] ** 2, X[:, 0] * X[:, 1]]
    groups = np.repeat(np.arange(9), 10)
    here = select(X, y, groups, **KW)
    distributed = pytest.importorskip("distributed")
    with distributed.Client(cluster, set_as_default=False) as client:
        there = select(X, y, groups, scheduler=client, **KW)
    assert_same_candidates(there.candidates, here.candidates)
    assert len(here.candidates) == 2 * 2 * KW["n_trials"]
    np.testing.assert_array_equal(there.predict(X), here.predict(X))


@pytest.mark.parametrize("form", ["journal://{dir}/trials.log", "{dir}/trials.log", "sqlite:///{dir}/trials.db"])
def test_a_storage_holds_the_trials_of_the_in_memory_run_and_a_rerun_reads_them_back(tmp_path, local, form):
    url = form.format(dir=tmp_path)
    first = select_step_map(runs(), storage=url, study_name="t", **KW)
    assert exact(first) == exact(local)
    storage = open_storage(url)
    names = optuna.get_all_study_names(storage)
    assert len(names) == 2 and all(n.startswith("surrosim:t:") and ":seed" in n for n in names)
    # the rerun evaluates nothing: its measured latencies are the stored ones, and no trial is added
    again = select_step_map(runs(), storage=url, study_name="t", **KW)
    assert [c.latency_median_us for c in again.candidates] == [c.latency_median_us for c in first.candidates]
    assert exact(again) == exact(first)
    assert sum(len(optuna.load_study(study_name=n, storage=storage).trials) for n in names) == 2 * KW["n_trials"]


def test_other_data_or_seed_opens_other_studies(tmp_path):
    url = str(tmp_path / "trials.log")
    kw = {**KW, "n_trials": 1}
    select_step_map(runs(), storage=url, **kw)
    select_step_map(runs()[::-1], storage=url, **kw)        # other data (order of the trajectories)
    select_step_map(runs(), storage=url, **{**kw, "seed": 5})
    assert len(optuna.get_all_study_names(open_storage(url))) == 3 * len(FAMILIES)


def test_a_larger_budget_extends_the_study_with_the_same_first_trials(tmp_path):
    url = str(tmp_path / "trials.log")
    small = select_step_map(runs(), storage=url, sampler="random", **{**KW, "n_trials": 2})
    big = select_step_map(runs(), storage=url, sampler="random", **{**KW, "n_trials": 4})
    fresh = select_step_map(runs(), sampler="random", **{**KW, "n_trials": 4})
    assert exact(big) == exact(fresh)
    kept = {(c.family, c.trial): c.latency_median_us for c in small.candidates}
    assert {(c.family, c.trial): c.latency_median_us for c in big.candidates if c.trial < 2} == kept


def test_the_trial_seeded_sampler_draws_from_the_number_alone():
    dist = optuna.distributions.FloatDistribution(1e-6, 1.0, log=True)

    def draws(order):
        study = optuna.create_study(sampler=TrialSeededSampler(7))
        got = {}
        for k in order:
            trial = optuna.trial.create_trial(params={}, distributions={}, value=0.0)
            trial.number = k
            got[k] = study.sampler.sample_independent(study, trial, "alpha", dist)
        return got

    a, b = draws([0, 1, 2, 3]), draws([3, 1, 0, 2])
    assert a == b and len(set(a.values())) == 4
    other = optuna.create_study(sampler=TrialSeededSampler(8))
    t0 = optuna.trial.create_trial(params={}, distributions={}, value=0.0)
    t0.number = 0
    assert other.sampler.sample_independent(other, t0, "alpha", dist) != a[0]


_SCRIPT = textwrap.dedent("""
    import json, sys
    from surrosim.surrogates.selection import select_step_map
    from surrosim.surrogates.tests.test_cluster import KW, EXACT, runs

    url, n_trials, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    rep = select_step_map(runs(), storage=url, sampler="random", study_name="shared", **{**KW, "n_trials": n_trials})
    rows = [{f: getattr(c, f) for f in EXACT + ("latency_median_us",)} for c in rep.candidates]
    with open(out, "w") as f:
        json.dump({"candidates": rows, "chosen": [rep.chosen[0].family, rep.chosen[0].trial]}, f, default=list)
""")


def _spawn(tmp_path, url: str, n_trials: int, tag: str) -> tuple[subprocess.Popen, object]:
    script = tmp_path / "shared_selection.py"
    script.write_text(_SCRIPT)
    out = tmp_path / f"{tag}.json"
    return subprocess.Popen([sys.executable, str(script), url, str(n_trials), str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True), out


def _result(proc: subprocess.Popen, out) -> dict:
    log_text, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, log_text
    return json.loads(out.read_text())


def _normal(rep) -> dict:
    """A report as the script writes it, through JSON (tuples become lists)."""
    rows = [{f: getattr(c, f) for f in EXACT} for c in rep.candidates]
    return json.loads(json.dumps({"candidates": rows, "chosen": [rep.chosen[0].family, rep.chosen[0].trial]},
                                 default=list))


def _without_latency(doc: dict) -> dict:
    return {**doc, "candidates": [{k: v for k, v in c.items() if k != "latency_median_us"} for c in doc["candidates"]]}


@pytest.mark.slow   # two fresh Python processes importing the stack
def test_two_processes_sharing_one_journal_finish_with_the_single_process_trials(tmp_path):
    url = f"journal://{tmp_path}/shared.log"
    single = _normal(select_step_map(runs(), sampler="random", **{**KW, "n_trials": 4}))
    # one after the other: the second runs only the trials the first left, and reads the first's back
    a = _result(*_spawn(tmp_path, url, 2, "a"))
    b = _result(*_spawn(tmp_path, url, 4, "b"))
    assert _without_latency(b) == single
    lat_a = {(c["family"], c["trial"]): c["latency_median_us"] for c in a["candidates"]}
    assert {(c["family"], c["trial"]): c["latency_median_us"] for c in b["candidates"] if c["trial"] < 2} == lat_a
    # at the same time, on a fresh journal: both finish, each trial is run once, both report it all
    url2 = f"journal://{tmp_path}/together.log"
    procs = [_spawn(tmp_path, url2, 4, tag) for tag in ("c", "d")]
    c, d = (_result(*p) for p in procs)
    assert c == d and _without_latency(c) == single
    storage = open_storage(url2)
    for name in optuna.get_all_study_names(storage):
        done = [t.number for t in optuna.load_study(study_name=name, storage=storage).trials
                if t.state == optuna.trial.TrialState.COMPLETE]
        assert sorted(done) == [0, 1, 2, 3]


def test_failed_and_abandoned_trials_are_replaced_with_a_warning_for_the_abandoned(tmp_path, monkeypatch, caplog):
    url = str(tmp_path / "trials.log")
    kw = {**KW, "families": ("Polynomial",), "sampler": "random"}
    select_step_map(runs(), storage=url, **{**kw, "n_trials": 2})
    storage = open_storage(url)
    [name] = optuna.get_all_study_names(storage)
    study = optuna.load_study(study_name=name, storage=storage)
    study.tell(study.ask(), state=optuna.trial.TrialState.FAIL)   # trial 2: its process was interrupted
    study.ask()                                                    # trial 3: its process died while fitting
    monkeypatch.setattr(studies, "STALE_AFTER_S", 0.0)
    monkeypatch.setattr(studies, "STALE_FACTOR", 0.0)
    with caplog.at_level(logging.WARNING, logger="surrosim.surrogates.studies"):
        rep = select_step_map(runs(), storage=url, **{**kw, "n_trials": 4})
    assert [c.trial for c in rep.candidates] == [0, 1, 4, 5]
    assert "trials [3]" in caplog.text and "in their place" in caplog.text


def test_storage_urls_are_checked_before_any_work(tmp_path):
    for good in (None, str(tmp_path / "t.log"), f"journal://{tmp_path}/t.log", f"sqlite:///{tmp_path}/t.db"):
        check_storage_url(good)
    assert isinstance(open_storage(f"journal://{tmp_path}/t.log"), optuna.storages.JournalStorage)
    assert isinstance(open_storage(f"sqlite:///{tmp_path}/t.db"), optuna.storages.RDBStorage)
    with pytest.raises(ValidationError, match=r"--optuna-storage: .*redis.*journal.*sqlite"):
        check_storage_url("redis://host:6379", "--optuna-storage")
    with pytest.raises(ValidationError, match="does not exist"):
        check_storage_url(str(tmp_path / "missing" / "t.log"))
    with pytest.raises(ValidationError, match="folder .*missing.* of the database"):
        check_storage_url(f"sqlite:///{tmp_path}/missing/t.db")
    with pytest.raises(ValidationError, match="is a folder"):
        check_storage_url(str(tmp_path))
    with pytest.raises(ValidationError, match="names no journal file"):
        check_storage_url("journal://")
    with pytest.raises(ValidationError, match=r"sampler = 'grid' is not one of \['tpe', 'random'\]"):
        select_step_map(runs(), sampler="grid", **KW)


def test_a_scheduler_of_no_known_form_is_refused_naming_the_field():
    with pytest.raises(ValidationError, match=r"select_step_map: scheduler: 'nonsense://x' is not a Dask address"):
        select_step_map(runs(), scheduler="nonsense://x", **KW)
    with pytest.raises(ValidationError, match=r"select: scheduler: 'h' is not a Dask address .*missing port"):
        select(np.zeros((20, 1)), np.zeros(20), np.repeat(np.arange(4), 5), scheduler="h", **KW)
