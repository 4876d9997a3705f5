"""DSM figures like the paper's Figures 5–7: original, ordered, partitioned, and the cascade (PNG).

matplotlib is imported inside the functions, with the non-interactive Agg backend.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .dsm import CONVENTION, DSM
from .result import Decomposition

__all__ = ["plot_dsm", "write_figures"]

LABEL_LIMIT = 60  # above: no element names, a fixed-size figure, marks as one scatter per kind
LARGE_SIZE = 12.0  # in, the axes of a DSM with more than LABEL_LIMIT elements
CASCADE_MEMBERS = 12  # members listed per submodel in the cascade figure
CASCADE_LABELS = 16  # above: submodels drawn as their number and size
CASCADE_WIDTH = 40.0  # in, widest cascade figure


def plot_dsm(dsm: DSM, path: str | os.PathLike, *, order: Sequence[str] | None = None,
             blocks: Sequence[Sequence[str]] = (), torn: Sequence[tuple[str, str]] = (),
             title: str = "DSM") -> Path:
    """Draw ``dsm`` in ``order`` as a PNG: rows receivers, columns providers.

    Feedback marks (above the diagonal) are drawn in red, torn marks as hollow squares,
    and each block of ``blocks`` (consecutive in ``order``) as a box on the diagonal. Above
    ``LABEL_LIMIT`` (60) elements the figure keeps a fixed size and shows positions instead
    of names, so a DSM of 1,000 elements still draws in seconds.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    order = dsm.check_order(order if order is not None else dsm.elements, "plot_dsm")
    pos = {e: k for k, e in enumerate(order)}
    n = len(order)
    torn_set = {tuple(t) for t in torn}
    if n > LABEL_LIMIT:
        fig, ax = plt.subplots(figsize=(LARGE_SIZE + 1.0, LARGE_SIZE))
        _draw_large(dsm, ax, pos, torn_set)
    else:
        size = max(3.0, 0.45 * n + 1.5)
        fig, ax = plt.subplots(figsize=(size + 1.0, size))
        for k in range(n):
            ax.add_patch(Rectangle((k - 0.5, k - 0.5), 1, 1, color="0.25"))
        for m in dsm.marks:
            i, j = pos[m.receiver], pos[m.provider]
            feedback = j > i
            colour = "tab:red" if feedback else "tab:blue"
            if (m.receiver, m.provider) in torn_set:
                ax.add_patch(Rectangle((j - 0.3, i - 0.3), 0.6, 0.6, fill=False, edgecolor=colour, linewidth=1.5))
            else:
                ax.add_patch(Rectangle((j - 0.3, i - 0.3), 0.6, 0.6, color=colour))
    for b in blocks:
        ks = [pos[e] for e in b]
        lo, hi = min(ks), max(ks)
        ax.add_patch(Rectangle((lo - 0.5, lo - 0.5), hi - lo + 1, hi - lo + 1, fill=False,
                               edgecolor="black", linewidth=2.0 if n <= LABEL_LIMIT else 0.8))
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(n - 0.5, -0.5)
    if n <= LABEL_LIMIT:
        ax.set_xticks(range(n), order, rotation=60, ha="right")
        ax.set_yticks(range(n), order)
        ax.set_xticks([k + 0.5 for k in range(n - 1)], minor=True)
        ax.set_yticks([k + 0.5 for k in range(n - 1)], minor=True)
        ax.grid(which="minor", color="0.85")
        ax.tick_params(which="minor", length=0)
    ax.set_aspect("equal")
    ax.set_xlabel("provider (column)")
    ax.set_ylabel("receiver (row)")
    ax.set_title(title, fontsize=10)
    fig.text(0.01, 0.005, CONVENTION + "; red = feedback, hollow = torn", fontsize=6)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _draw_large(dsm: DSM, ax: Any, pos: dict[str, int], torn_set: set[tuple[str, ...]]) -> None:
    """Marks of a DSM too large for labels: one scatter per kind, positions only (ticks are positions)."""
    n = len(pos)
    cell = 0.8 * LARGE_SIZE * 72 / n  # points per row
    ax.plot([0, n - 1], [0, n - 1], color="0.25", linewidth=max(0.3, 0.5 * cell))
    kinds: dict[tuple[bool, bool], tuple[list[int], list[int]]] = {}
    for m in dsm.marks:
        i, j = pos[m.receiver], pos[m.provider]
        js, is_ = kinds.setdefault((j > i, (m.receiver, m.provider) in torn_set), ([], []))
        js.append(j)
        is_.append(i)
    for (feedback, is_torn), (js, is_) in sorted(kinds.items()):
        colour = "tab:red" if feedback else "tab:blue"
        ax.scatter(js, is_, s=max(0.5, (0.8 * cell) ** 2), marker="s", linewidths=0.5 if is_torn else 0,
                   facecolors="none" if is_torn else colour, edgecolors=colour)


def _plot_cascade(dec: Decomposition, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    subs = dec.submodels
    fig, ax = plt.subplots(figsize=(min(CASCADE_WIDTH, max(4.0, 2.6 * len(subs))), 2.4))
    for k, s in enumerate(subs):
        shown = s.members if len(s.members) <= CASCADE_MEMBERS else (
            *s.members[:CASCADE_MEMBERS - 1], f"... {len(s.members) - CASCADE_MEMBERS + 1} more")
        label = f"{s.name}\n" + "\n".join(shown) if len(subs) <= CASCADE_LABELS else f"{k + 1}\n({len(s.members)})"
        ax.text(k * 3.0, 0, label, ha="center", va="center", fontsize=8 if len(subs) <= CASCADE_LABELS else 4,
                bbox={"boxstyle": "round", "facecolor": "0.92" if not s.sink else "0.8"})
        if k:
            ax.annotate("", xy=(k * 3.0 - 1.1, 0), xytext=((k - 1) * 3.0 + 1.1, 0),
                        arrowprops={"arrowstyle": "->"})
    for t in dec.torn:
        ks = [k for k, s in enumerate(subs) if t.consumer in s.members or t.provider in s.members]
        if len(ks) == 2:
            a, b = ks
            ax.annotate("", xy=(a * 3.0, 0.55), xytext=(b * 3.0, 0.55),
                        arrowprops={"arrowstyle": "->", "linestyle": "--", "connectionstyle": "arc3,rad=0.3"})
    ax.set_xlim(-1.5, 3.0 * (len(subs) - 1) + 1.5)
    ax.set_ylim(-1.2, 1.4)
    ax.axis("off")
    ax.set_title("cascade of submodels (dashed: torn, previous step)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_figures(dec: Decomposition, directory: str | os.PathLike) -> dict[str, Path]:
    """Write ``dsm_original.png``, ``dsm_ordered.png``, ``dsm_partitioned.png`` and ``cascade.png``.

    Like the paper's Figures 5 (ordered DSM), 6 (partitioned) and 7 (cascade of submodels).
    Returns the paths by figure name.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    torn = [(t.consumer, t.provider) for t in dec.torn]
    return {
        "original": plot_dsm(dec.dsm, d / "dsm_original.png", title="DSM, original order"),
        "ordered": plot_dsm(dec.dsm, d / "dsm_ordered.png", order=dec.order,
                            title=f"DSM, ordered ({dec.feedback_original} -> {dec.feedback_ordered} feedback marks)"),
        "partitioned": plot_dsm(dec.dsm, d / "dsm_partitioned.png", order=dec.order, blocks=dec.blocks, torn=torn,
                                title=f"DSM, partitioned: {len(dec.submodels)} submodels"),
        "cascade": _plot_cascade(dec, d / "cascade.png"),
    }
