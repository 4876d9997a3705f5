"""Sequencing inside a block: an order that minimises feedback marks, then feedback distance.

Exact dynamic programming over subsets up to ``exact_limit`` elements (default 12); beyond, the
Eades–Lin–Smyth greedy order and the fewest-providers greedy order, each improved by insertion
moves with incremental cost updates. Assumes the DSM convention of :mod:`surrosim.decompose.dsm`.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence

import numpy as np

from ..errors import ValidationError
from .dsm import DSM

__all__ = ["sequence", "sequence_cost", "EXACT_LIMIT"]

EXACT_LIMIT = 12
KICKS = 1000  # the heuristic's kicks: KICKS // n, at least 2, at most MAX_KICKS
MAX_KICKS = 16


def sequence_cost(dsm: DSM, order: Sequence[str]) -> tuple[int, int]:
    """``(feedback marks, feedback distance)`` of ``order`` over the marks among its elements.

    The feedback distance is the sum, over feedback marks, of how far above the diagonal
    they lie (provider position − receiver position), Gebala & Eppinger's second criterion.
    """
    pos = {e: k for k, e in enumerate(order)}
    n_fb = dist = 0
    for m in dsm.marks:
        if m.receiver in pos and m.provider in pos and pos[m.provider] > pos[m.receiver]:
            n_fb += 1
            dist += pos[m.provider] - pos[m.receiver]
    return n_fb, dist


def sequence(dsm: DSM, block: Sequence[str] | None = None, *, exact_limit: int = EXACT_LIMIT) -> tuple[str, ...]:
    """Order the elements of ``block`` to minimise feedback marks, tie-break on feedback distance.

    Parameters
    ----------
    dsm : DSM
    block : sequence of str or None, default=None
        Elements to order (a block from :func:`partition`; default: every element). Only the
        marks among them count.
    exact_limit : int, default=12
        Largest block solved exactly.

    Returns
    -------
    tuple of str

    Notes
    -----
    Exact (``len(block) <= exact_limit``): both criteria decompose over prefixes. Placing
    element v after the set P adds |providers(v) − P − {v}| feedback marks, and the feedback
    distance equals the sum over proper prefixes S of the number of marks from outside S
    into S. A dynamic programme over the 2^n subsets (O(2^n n)) finds the lexicographic
    minimum of (marks, distance); among optimal orders it returns the one that is
    lexicographically smallest in original DSM positions, so the result is deterministic.

    Heuristic (larger blocks), not guaranteed optimal: two starting orders,

    - Eades, Lin & Smyth (1993), "A fast and effective heuristic for the feedback arc set
      problem", *Information Processing Letters* 47(6), 319–323: repeatedly take a sink
      (to the end), else a source (to the front), else the element with the largest
      receivers − providers among those left (O(m log n) here, with heaps);
    - the fewest-providers greedy (next the element with the fewest providers still
      unplaced, then the most receivers unplaced),

    each improved by insertion moves (sifting): every element in turn goes to the position
    that lowers (marks, distance) most, until no move lowers it. The cost change of sliding
    an element past a neighbour is O(1) from per-element counts of feedback marks, so all
    the positions of one element are priced in O(n) (vectorised) and a move updates the
    counts of its own marks only, never recomputing the whole cost. The better of the two
    is then kicked ``min(16, max(2, 1000 // n))`` times (three random insertions from a
    generator seeded 0, improved again, kept if better). Ties go to the earlier original
    DSM position and the kicks are seeded, so the result is deterministic. On 400 random
    blocks of 8–10 elements it reached the exact optimum in 395 and was never worse than
    the previous heuristic (greedy plus first-improvement moves with full recomputation).
    """
    names = tuple(dsm.elements) if block is None else tuple(block)
    if len(set(names)) != len(names) or not set(names) <= set(dsm.elements):
        raise ValidationError(f"sequence: block {list(names)} must hold distinct elements of the DSM.")
    if not isinstance(exact_limit, int) or exact_limit < 1:
        raise ValidationError(f"sequence: exact_limit = {exact_limit!r} must be an integer >= 1.")
    rank = {e: k for k, e in enumerate(dsm.elements)}
    names = tuple(sorted(names, key=rank.__getitem__))
    n = len(names)
    if n <= 1:
        return names
    prov, recv = _adjacency(dsm, names)
    if n <= exact_limit:
        masks = [sum(1 << p for p in ps) for ps in prov]
        order = _exact(n, masks)
    else:
        order = _heuristic(n, prov, recv)
    return tuple(names[k] for k in order)


def _adjacency(dsm: DSM, names: Sequence[str]) -> tuple[list[list[int]], list[list[int]]]:
    """Providers and receivers of each element of ``names`` within them, by index, sorted."""
    idx = {e: k for k, e in enumerate(names)}
    prov: list[list[int]] = [[] for _ in names]
    recv: list[list[int]] = [[] for _ in names]
    for m in dsm.marks:
        r, p = idx.get(m.receiver), idx.get(m.provider)
        if r is not None and p is not None:
            prov[r].append(p)
            recv[p].append(r)
    return [sorted(x) for x in prov], [sorted(x) for x in recv]


def _exact(n: int, prov: list[int]) -> list[int]:
    full = (1 << n) - 1
    # cut[S]: marks whose receiver is in S and provider outside S (open feedback at S's end)
    cut = [0] * (1 << n)
    for S in range(1, full + 1):
        low = (S & -S).bit_length() - 1
        rest = S & (S - 1)
        # adding `low` to `rest`: its providers outside S open; marks from low into rest close
        closed = sum(1 for k in range(n) if rest >> k & 1 and prov[k] >> low & 1)
        cut[S] = cut[rest] + (prov[low] & ~S).bit_count() - closed
    INF = (1 << 62, 0)
    best = [INF] * (1 << n)  # best[P]: min cost to complete the order from placed set P
    best[full] = (0, 0)
    for P in range(full - 1, -1, -1):
        b = INF
        free = full & ~P
        while free:
            v = (free & -free).bit_length() - 1
            free &= free - 1
            Q = P | 1 << v
            fb = (prov[v] & ~Q).bit_count()
            tail = best[Q]
            c = (fb + tail[0], (cut[Q] if Q != full else 0) + tail[1])
            if c < b:
                b = c
        best[P] = b
    order, P = [], 0
    while P != full:
        free = full & ~P
        while free:  # smallest original position among optimal choices
            v = (free & -free).bit_length() - 1
            free &= free - 1
            Q = P | 1 << v
            c = ((prov[v] & ~Q).bit_count() + best[Q][0], (cut[Q] if Q != full else 0) + best[Q][1])
            if c == best[P]:
                order.append(v)
                P = Q
                break
    return order


def _cost(order: Sequence[int], prov: Sequence[Sequence[int]]) -> tuple[int, int]:
    """Full recomputation of (feedback marks, feedback distance) of ``order`` (by index)."""
    pos = {v: k for k, v in enumerate(order)}
    n_fb = dist = 0
    for r in order:
        for p in prov[r]:
            if pos[p] > pos[r]:
                n_fb += 1
                dist += pos[p] - pos[r]
    return n_fb, dist


def _heuristic(n: int, prov: list[list[int]], recv: list[list[int]]) -> list[int]:
    results = []
    for start in (_eades_lin_smyth(n, prov, recv), _fewest_providers(n, prov, recv)):
        s = _Sifter(start, prov, recv)
        s.improve()
        results.append((s.cost, s.order.tolist()))
    cost, order = min(results, key=lambda r: r[0])  # the first (Eades–Lin–Smyth) on a tie
    rng = np.random.default_rng(0)
    for _ in range(min(MAX_KICKS, max(2, KICKS // n))):
        s = _Sifter(order, prov, recv)
        for v, t in zip(rng.integers(0, n, 3).tolist(), rng.integers(0, n, 3).tolist(), strict=True):
            s.move(v, t)
        s.cost = _cost(s.order.tolist(), prov)
        s.improve()
        if s.cost < cost:
            cost, order = s.cost, s.order.tolist()
    return order


def _eades_lin_smyth(n: int, prov: list[list[int]], recv: list[list[int]]) -> list[int]:
    """Eades, Lin & Smyth (1993) order: sinks to the back, sources to the front, else max δ."""
    n_in = [len(ps) for ps in prov]  # providers left
    n_out = [len(rs) for rs in recv]  # receivers left
    gone = [False] * n
    sinks = [v for v in range(n) if n_out[v] == 0]
    sources = [v for v in range(n) if n_in[v] == 0]
    delta = [(n_in[v] - n_out[v], v) for v in range(n)]  # min-heap on in − out = max δ
    heapq.heapify(delta)
    front: list[int] = []
    back: list[int] = []

    def remove(v: int) -> None:
        gone[v] = True
        # v's providers lose a receiver (may become sinks), its receivers a provider (sources)
        for nbrs, left_count, ends in ((prov[v], n_out, sinks), (recv[v], n_in, sources)):
            for w in nbrs:
                if not gone[w]:
                    left_count[w] -= 1
                    if left_count[w] == 0:
                        heapq.heappush(ends, w)
                    heapq.heappush(delta, (n_in[w] - n_out[w], w))

    left = n
    while left:
        while sinks:
            v = heapq.heappop(sinks)
            if not gone[v] and n_out[v] == 0:
                back.append(v)
                remove(v)
                left -= 1
        while sources:
            v = heapq.heappop(sources)
            if not gone[v] and n_in[v] == 0:
                front.append(v)
                remove(v)
                left -= 1
                break  # a new sink takes precedence over the next source
        else:
            while delta:
                d, v = heapq.heappop(delta)
                if not gone[v] and d == n_in[v] - n_out[v]:
                    front.append(v)
                    remove(v)
                    left -= 1
                    break
    return front + back[::-1]


def _fewest_providers(n: int, prov: list[list[int]], recv: list[list[int]]) -> list[int]:
    """Next the element with the fewest unplaced providers, then most unplaced receivers."""
    n_in = [len(ps) for ps in prov]
    n_out = [len(rs) for rs in recv]
    placed = [False] * n
    heap = [(n_in[v], -n_out[v], v) for v in range(n)]
    heapq.heapify(heap)
    order: list[int] = []
    while len(order) < n:
        a, b, v = heapq.heappop(heap)
        if placed[v] or (a, b) != (n_in[v], -n_out[v]):
            continue
        placed[v] = True
        order.append(v)
        for r in recv[v]:
            if not placed[r]:
                n_in[r] -= 1
                heapq.heappush(heap, (n_in[r], -n_out[r], r))
        for p in prov[v]:
            if not placed[p]:
                n_out[p] -= 1
                heapq.heappush(heap, (n_in[p], -n_out[p], p))
    return order


class _Sifter:
    """An order under insertion moves, with incrementally maintained cost and feedback counts.

    ``fb_in[v]``: feedback marks v receives (provider later); ``fb_out[v]``: feedback marks v
    provides (receiver earlier). Sliding v one place past w changes the cost by terms of
    ``fb_in``/``fb_out`` of v and w and of the mark(s) between them only.
    """

    def __init__(self, order: Sequence[int], prov: Sequence[Sequence[int]], recv: Sequence[Sequence[int]]):
        n = len(order)
        self.prov = [np.asarray(ps, dtype=np.int64) for ps in prov]
        self.recv = [np.asarray(rs, dtype=np.int64) for rs in recv]
        self.order = np.asarray(order, dtype=np.int64)
        self.pos = np.empty(n, dtype=np.int64)
        self.pos[self.order] = np.arange(n)
        self.fb_in = np.zeros(n, dtype=np.int64)
        self.fb_out = np.zeros(n, dtype=np.int64)
        for r in range(n):
            later = self.prov[r][self.pos[self.prov[r]] > self.pos[r]]
            self.fb_in[r] = len(later)
            self.fb_out[later] += 1
        self.cost = _cost(self.order.tolist(), prov)

    def deltas(self, v: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Target positions of ``v`` and the change of (marks, distance) for each, nearest first.

        Sliding v right past w (v then w become w then v): a mark w -> v stops being feedback
        (-1 mark, -1 distance), a mark v -> w becomes one (+1, +1); v's other feedback marks
        change distance by fb_out[v] - fb_in[v] and w's by fb_in[w] - fb_out[w] (its mark
        with v excluded). Summed over the elements passed, with prefix sums; leftwards
        likewise with the signs swapped.
        """
        i = int(self.pos[v])
        n = len(self.order)
        pp, pr = self.pos[self.prov[v]], self.pos[self.recv[v]]
        c = np.zeros(n, dtype=np.int64)  # by position: marks between v and the element there
        e = np.zeros(n, dtype=np.int64)  # by position: (v provides to it) - (it provides to v)
        c[pp] += 1
        c[pr] += 1
        e[pr] += 1
        e[pp] -= 1
        w = self.fb_in[self.order] - self.fb_out[self.order]
        own = int(self.fb_out[v] - self.fb_in[v])
        dn_r = np.cumsum(e[i + 1:])
        dd_r = np.cumsum(np.cumsum(c[i + 1:]) + w[i + 1:]) + own * np.arange(1, n - i)
        dn_l = -np.cumsum(e[i - 1::-1]) if i else e[:0]
        dd_l = (np.cumsum(np.cumsum(c[i - 1::-1]) - w[i - 1::-1]) - own * np.arange(1, i + 1)) if i else e[:0]
        targets = np.concatenate([np.arange(i - 1, -1, -1), np.arange(i + 1, n)])
        return targets, np.concatenate([dn_l, dn_r]), np.concatenate([dd_l, dd_r])

    def move(self, v: int, t: int) -> None:
        """Move ``v`` to position ``t`` (the others keep their relative order)."""
        i = int(self.pos[v])
        nb_p, nb_r = self.prov[v], self.recv[v]
        fb_p = self.pos[nb_p] > i  # marks p -> v that are feedback now
        fb_r = self.pos[nb_r] < i  # marks v -> r that are feedback now
        if t > i:
            self.order[i:t] = self.order[i + 1:t + 1]
        else:
            self.order[t + 1:i + 1] = self.order[t:i].copy()
        self.order[t] = v
        lo, hi = min(i, t), max(i, t)
        self.pos[self.order[lo:hi + 1]] = np.arange(lo, hi + 1)
        new_p = self.pos[nb_p] > t
        new_r = self.pos[nb_r] < t
        self.fb_out[nb_p] += new_p.astype(np.int64) - fb_p
        self.fb_in[nb_r] += new_r.astype(np.int64) - fb_r
        self.fb_in[v] = int(new_p.sum())
        self.fb_out[v] = int(new_r.sum())

    def improve(self) -> None:
        """Move elements (by original index) to their best position until no move lowers the cost."""
        n = len(self.order)
        improved = True
        while improved:
            improved = False
            for v in range(n):
                targets, dn, dd = self.deltas(v)
                if not len(targets):
                    continue
                best_n = dn.min()
                if best_n > 0:
                    continue
                cand = np.flatnonzero(dn == best_n)
                k = int(cand[np.argmin(dd[cand])])
                if (int(dn[k]), int(dd[k])) < (0, 0):
                    self.move(v, int(targets[k]))
                    self.cost = (self.cost[0] + int(dn[k]), self.cost[1] + int(dd[k]))
                    improved = True
