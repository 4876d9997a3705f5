"""The vehicle's left-right mirror on signal columns: which change sign, which swap sides.

A symmetric car driven with the steering negated runs the mirror image of a run: lateral,
yaw, roll and steering quantities change sign, left and right wheels swap, the rest stays.
:func:`mirror_maps` turns column names into the signed permutation that
:class:`~surrosim.surrogates.Symmetric` needs; :func:`mirror_run` mirrors a trajectory.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["mirror_run", "mirror_maps", "stack_maps", "mirror_groups", "ODD_STEMS"]

#: Column stems that change sign under the mirror (prefixes ending in ``_`` match any column they start).
ODD_STEMS = ("steering_wheel_angle", "lateral_", "yaw_rate", "slip_angle", "tire_slip_angle", "aligning_moment",
             "wheel_lateral_velocity", "heading", "y", "roll", "handling.vy", "handling.r", "handling.psi",
             "handling.y_pos", "tire.relaxed_slip_angle", "tire.damping_slip_angle", "suspension.phi",
             "suspension.dphi")
_SIDES = {"_fl": "_fr", "_fr": "_fl", "_rl": "_rr", "_rr": "_rl"}


def _image(c: str) -> tuple[str, float]:
    stem, side = (c[:-3], c[-3:]) if c[-3:] in _SIDES else (c, "")
    odd = stem in ODD_STEMS or any(stem.startswith(p) for p in ODD_STEMS if p.endswith("_"))
    return (stem + _SIDES[side] if side else c), (-1.0 if odd else 1.0)


def mirror_run(run: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The left-right mirror image of one trajectory (column -> values)."""
    out = {}
    for c in run:
        src, sign = _image(c)
        out[c] = sign * run[src] if src in run else sign * run[c]
    return out


def mirror_maps(columns: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Index permutation and signs of the mirror on ``columns``: ``mirrored = sign * v[perm]``.

    A per-wheel column whose partner is not among ``columns`` maps to itself (a caller
    mirroring such a set is not exactly symmetric; :func:`mirror_groups` keeps pairs together).
    """
    cols = list(columns)
    index = {c: i for i, c in enumerate(cols)}
    perm, sign = [], []
    for c in cols:
        src, s = _image(c)
        perm.append(index.get(src, index[c]))
        sign.append(s)
    return np.array(perm, dtype=np.int64), np.array(sign)


def stack_maps(maps: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """One (perm, sign) over stacked column blocks (e.g. the lag blocks of a step map's regressor)."""
    perms, signs, off = [], [], 0
    for perm, sign in maps:
        perms.append(np.asarray(perm) + off)
        signs.append(np.asarray(sign))
        off += len(perm)
    return np.concatenate(perms).astype(np.int64), np.concatenate(signs)


def mirror_groups(columns: Sequence[str]) -> list[list[str]]:
    """``columns`` split into the smallest groups the mirror maps onto themselves (wheel pairs stay together)."""
    perm, _ = mirror_maps(columns)
    cols, seen, out = list(columns), set(), []
    for i in range(len(cols)):
        if i in seen:
            continue
        group = sorted({i, int(perm[i])})
        seen.update(group)
        out.append([cols[j] for j in group])
    return out
