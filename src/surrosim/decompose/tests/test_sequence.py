"""The sequencing heuristic: quality against the exact optimum and the previous heuristic,
incremental cost updates against full recomputation, determinism; the random DSM generator."""

import importlib
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from surrosim.decompose import DSM, decompose, sequence, sequence_cost, write_figures
from surrosim.decompose.bench import bench_decompose, random_dsm
from surrosim.errors import ValidationError

seq = importlib.import_module("surrosim.decompose.sequence")  # the package re-exports the function


def _previous_heuristic(dsm: DSM) -> tuple[str, ...]:
    """The heuristic before issue 14, kept as a reference: greedy, then first-improvement
    single-element moves, each trial priced by a full recomputation (O(n^2) trials a pass)."""
    names = dsm.elements
    n = len(names)
    idx = {e: k for k, e in enumerate(names)}
    prov, recv = [0] * n, [0] * n
    for m in dsm.marks:
        prov[idx[m.receiver]] |= 1 << idx[m.provider]
        recv[idx[m.provider]] |= 1 << idx[m.receiver]

    def cost(order):
        pos = {v: k for k, v in enumerate(order)}
        return (sum(1 for r in order for p in range(n) if prov[r] >> p & 1 and pos[p] > pos[r]),
                sum(pos[p] - pos[r] for r in order for p in range(n) if prov[r] >> p & 1 and pos[p] > pos[r]))

    placed, order = 0, []
    for _ in range(n):
        cand = [v for v in range(n) if not placed >> v & 1]
        v = min(cand, key=lambda v: ((prov[v] & ~placed & ~(1 << v)).bit_count(), -(recv[v] & ~placed).bit_count(), v))
        order.append(v)
        placed |= 1 << v
    best = cost(order)
    improved = True
    while improved:
        improved = False
        for i in range(n):
            for j in range(n):
                trial = order[:i] + order[i + 1:]
                trial.insert(j, order[i])
                if i != j and cost(trial) < best:
                    order, best, improved = trial, cost(trial), True
                    break
            if improved:
                break
    return tuple(names[k] for k in order)


@pytest.mark.parametrize("seed", range(12))
def test_heuristic_is_never_worse_than_the_previous_one_and_close_to_exact(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(8, 11))
    dsm = DSM.from_json(random_dsm(n, int(rng.integers(2 * n, 4 * n)), seed=seed))
    exact = sequence_cost(dsm, sequence(dsm))  # n <= EXACT_LIMIT: the optimum
    heur = sequence(dsm, exact_limit=1)
    assert sorted(heur) == sorted(dsm.elements)
    assert exact <= sequence_cost(dsm, heur) <= sequence_cost(dsm, _previous_heuristic(dsm))
    assert sequence_cost(dsm, heur)[0] == exact[0]  # the feedback count is optimal on these


@st.composite
def _block(draw):
    n = draw(st.integers(2, 9))
    pairs = [(u, v) for u in range(n) for v in range(n) if u != v]
    edges = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=len(pairs)))
    prov = [sorted(u for u, v in edges if v == r) for r in range(n)]
    recv = [sorted(v for u, v in edges if u == p) for p in range(n)]
    order = draw(st.permutations(range(n)))
    return n, prov, recv, order, draw(st.integers(0, n - 1))


@settings(max_examples=150, deadline=None)
@given(_block())
def test_incremental_move_costs_equal_full_recomputation(block):
    n, prov, recv, order, v = block
    s = seq._Sifter(order, prov, recv)
    assert s.cost == seq._cost(order, prov)
    targets, dn, dd = s.deltas(v)
    assert sorted(targets.tolist()) == [t for t in range(n) if t != s.pos[v]]
    for t, a, b in zip(targets.tolist(), dn.tolist(), dd.tolist(), strict=True):
        moved = seq._Sifter(order, prov, recv)
        moved.move(v, t)
        assert moved.order[t] == v and sorted(moved.order.tolist()) == list(range(n))
        assert seq._cost(moved.order.tolist(), prov) == (s.cost[0] + a, s.cost[1] + b)
        fresh = seq._Sifter(moved.order.tolist(), prov, recv)  # the counts a move updates
        assert (moved.fb_in == fresh.fb_in).all() and (moved.fb_out == fresh.fb_out).all()


def test_improve_keeps_its_running_cost_exact_on_a_large_block():
    d = DSM.from_json(random_dsm(120, seed=3))
    names = d.elements
    prov, recv = seq._adjacency(d, names)
    s = seq._Sifter(seq._eades_lin_smyth(len(names), prov, recv), prov, recv)
    before = s.cost
    s.improve()
    assert s.cost == seq._cost(s.order.tolist(), prov) < before


def test_sequence_is_deterministic_and_ignores_the_edge_listing_order():
    data = random_dsm(60, seed=5)
    order = sequence(DSM.from_json(data))
    assert sequence(DSM.from_json(data)) == order
    shuffled = {"elements": data["elements"], "edges": data["edges"][::-1]}
    assert sequence(DSM.from_json(shuffled)) == order


def test_eades_lin_smyth_puts_sources_first_and_sinks_last():
    # a -> b -> c -> a (a cycle), s -> a (source), c -> t (sink)
    d = DSM.from_json({"elements": ["t", "c", "b", "a", "s"],
                       "edges": [["a", "b"], ["b", "c"], ["c", "a"], ["s", "a"], ["c", "t"]]})
    prov, recv = seq._adjacency(d, d.elements)
    order = [d.elements[k] for k in seq._eades_lin_smyth(5, prov, recv)]
    assert order[0] == "s" and order[-1] == "t"
    assert sequence_cost(d, order)[0] == 1


def test_random_dsm_is_seeded_and_reads_as_a_dsm_file(tmp_path):
    a = random_dsm(200, seed=7)
    assert a == random_dsm(200, seed=7) and a != random_dsm(200, seed=8)
    f = tmp_path / "dsm.json"
    f.write_text(json.dumps(a))
    d = DSM.from_json(f)  # distinct edges, no self-loops, known names: the file checks pass
    assert len(d.elements) == 200 and len(d.marks) == 800
    assert len(random_dsm(10, 90)["edges"]) == 90  # every pair


@pytest.mark.parametrize(("args", "match"), [((1,), "n_elements = 1"), ((4, 13), r"n_edges = 13 .*\[0, 12\]"),
                                             ((4, -1), "n_edges = -1")])
def test_random_dsm_refuses_impossible_sizes(args, match):
    with pytest.raises(ValidationError, match=match):
        random_dsm(*args)


def test_bench_decompose_reports_each_size():
    rows = bench_decompose((15, 30), repeats=1, command=False)
    assert [r["elements"] for r in rows] == [15, 30]
    for r in rows:
        assert r["edges"] == 4 * r["elements"] and r["command_s"] is None and r["command_cpu_s"] is None
        assert r["sequence_s"] > 0 and r["analyze_s"] > 0 and r["sequence_cpu_s"] > 0
        assert 0 <= r["feedback_marks"] <= r["feedback_marks_original"]
    with pytest.raises(ValidationError, match="repeats = 0"):
        bench_decompose((15,), repeats=0)


def test_figures_of_a_dsm_too_large_for_labels(tmp_path):
    dec = decompose(DSM.from_json(random_dsm(64, seed=2)))
    paths = write_figures(dec, tmp_path / "fig")
    for p in paths.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
