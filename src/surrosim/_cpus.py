"""How many CPUs this process may use: the one answer every parallel path shares."""

from __future__ import annotations

import os

__all__ = ["default_workers"]


def default_workers() -> int:
    """Number of CPUs this process may use (affinity-aware), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
