"""Decomposition timings on seeded random DSMs: ``sequence`` alone and ``surrosim analyze --dsm``.

Timings are wall-clock medians on this machine, as it is loaded; compare only numbers from
the same call. :func:`random_dsm` also serves the tests (seeded, so the same seed gives the
same file).
"""

from __future__ import annotations

import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ValidationError
from .analysis import decompose
from .dsm import DSM
from .partition import partition
from .sequence import sequence

__all__ = ["random_dsm", "bench_decompose"]


def random_dsm(n_elements: int, n_edges: int | None = None, *, seed: int = 0) -> dict[str, Any]:
    """A random DSM in the file form ``surrosim analyze --dsm`` reads, seeded.

    Parameters
    ----------
    n_elements : int
        Elements, named ``e0``, ``e1``, ... (zero-padded to one width).
    n_edges : int or None, default=None
        Distinct edges ``[provider, receiver]``, drawn uniformly among the n(n − 1) ordered
        pairs (default 4 per element, the density of a 200-element, 797-edge FMU system).
    seed : int, default=0

    Returns
    -------
    dict
        ``{"elements": [...], "edges": [[u, v], ...]}``, edges sorted by provider then receiver.

    >>> random_dsm(3, 2, seed=1)["edges"]
    [['e1', 'e0'], ['e1', 'e2']]
    """
    if not isinstance(n_elements, int) or n_elements < 2:
        raise ValidationError(f"random_dsm: n_elements = {n_elements!r} must be an integer >= 2.")
    n_edges = 4 * n_elements if n_edges is None else n_edges
    pairs = n_elements * (n_elements - 1)
    if not isinstance(n_edges, int) or not 0 <= n_edges <= pairs:
        raise ValidationError(f"random_dsm: n_edges = {n_edges!r} must be an integer in [0, {pairs}] "
                              f"for {n_elements} elements.")
    rng = np.random.default_rng(seed)
    width = len(str(n_elements - 1))
    names = [f"e{k:0{width}d}" for k in range(n_elements)]
    ks = np.sort(rng.choice(pairs, size=n_edges, replace=False))
    u, r = ks // (n_elements - 1), ks % (n_elements - 1)
    v = np.where(r < u, r, r + 1)  # skip the diagonal
    return {"elements": names, "edges": [[names[a], names[b]] for a, b in zip(u.tolist(), v.tolist(), strict=True)]}


def _median_time(f: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """Median wall time, median CPU time (this process and its children, user + system), last result."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        c = _cpu()
        t = time.perf_counter()
        out = f()
        walls.append(time.perf_counter() - t)
        cpus.append(_cpu() - c)
    return statistics.median(walls), statistics.median(cpus), out


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench_decompose(sizes: Sequence[int] = (50, 200, 1000), *, repeats: int = 3, seed: int = 0,
                    command: bool = True) -> list[dict[str, Any]]:
    """Time the decomposition of random DSMs of each size (4 edges per element).

    Parameters
    ----------
    sizes : sequence of int, default=(50, 200, 1000)
        Elements of each DSM (:func:`random_dsm` with ``seed``).
    repeats : int, default=3
        Runs of each timing; the median is reported.
    seed : int, default=0
    command : bool, default=True
        Also time the whole command ``surrosim analyze --dsm FILE --json`` in a fresh
        interpreter (start-up and imports included, output discarded).

    Returns
    -------
    list of dict
        One per size: ``elements``, ``edges``, ``largest_block`` (elements in the largest
        circuit), ``sequence_s`` (``sequence`` of that block), ``analyze_s`` (read the file,
        :func:`decompose`, ``to_dict`` and JSON, in this process), ``command_s`` (the
        command, or None), each wall-clock with its CPU time beside it (``*_cpu_s``, user +
        system, the command's child process included: on a loaded machine the wall time
        includes waiting for a core), ``feedback_marks_original`` and ``feedback_marks`` (in
        the sequenced order).
    """
    if not isinstance(repeats, int) or repeats < 1:
        raise ValidationError(f"bench_decompose: repeats = {repeats!r} must be an integer >= 1.")
    rows = []
    with tempfile.TemporaryDirectory(prefix="surrosim-bench-dsm-") as tmp:
        for n in sizes:
            path = Path(tmp) / f"dsm_{n}.json"
            path.write_text(json.dumps(random_dsm(n, seed=seed)), encoding="utf-8")
            dsm = DSM.from_json(path)
            block = max(partition(dsm), key=len)
            seq_s, seq_cpu, _ = _median_time(lambda d=dsm, b=block: sequence(d, b), repeats)
            an_s, an_cpu, res = _median_time(lambda p=path: json.dumps(decompose(DSM.from_json(p)).to_dict()), repeats)
            res = json.loads(res)
            cmd_s = cmd_cpu = None
            if command:
                argv = [sys.executable, "-c", "from surrosim.cli import app; app()", "analyze", "--dsm", str(path), "--json"]
                cmd_s, cmd_cpu, _ = _median_time(lambda a=argv: subprocess.run(a, check=True, stdout=subprocess.DEVNULL),
                                                 repeats)
            rows.append({"elements": n, "edges": len(dsm.marks), "largest_block": len(block), "sequence_s": seq_s,
                         "sequence_cpu_s": seq_cpu, "analyze_s": an_s, "analyze_cpu_s": an_cpu, "command_s": cmd_s,
                         "command_cpu_s": cmd_cpu,
                         "feedback_marks_original": res["feedback_marks_original"],
                         "feedback_marks": res["feedback_marks"]})
    return rows
