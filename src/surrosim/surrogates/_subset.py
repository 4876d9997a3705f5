"""Subset selection that keeps kernel models (Kriging, RBF) usable on 10^5+ rows.

Both methods work in the standardised input space and return row indices of actual
training points, so an interpolating model still passes through the points it keeps.
"""

from __future__ import annotations

import numpy as np

from ..errors import ValidationError

__all__ = ["select_subset"]


def select_subset(Xs: np.ndarray, m: int, method: str, seed: int) -> np.ndarray:
    """Indices of at most ``m`` distinct rows of ``Xs`` (n, d) that cover the data.

    Parameters
    ----------
    Xs : ndarray of shape (n_samples, n_features)
        Standardised inputs.
    m : int
        Number of rows kept; all rows are kept when ``n_samples <= m``.
    method : {"kmeans", "maximin"}
        ``"kmeans"``: mini-batch k-means with ``m`` clusters, then the training point nearest
        each centre (follows the data density, so dense trajectory regions get more points).
        ``"maximin"``: greedy farthest-point selection from a seeded random start (even
        coverage of the sampled domain, edges included).
    seed : int
        Seed of every random choice.

    Returns
    -------
    idx : ndarray of shape (m_kept,), int64, sorted
    """
    n = Xs.shape[0]
    if n <= m:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    if method == "maximin":
        idx = np.empty(m, dtype=np.int64)
        idx[0] = rng.integers(n)
        d2 = np.sum((Xs - Xs[idx[0]]) ** 2, axis=1)
        for k in range(1, m):
            idx[k] = int(np.argmax(d2))
            np.minimum(d2, np.sum((Xs - Xs[idx[k]]) ** 2, axis=1), out=d2)
        return np.sort(idx)
    if method == "kmeans":
        from sklearn.cluster import (
            MiniBatchKMeans,  # at fit time only: loading a model never clusters
        )

        km = MiniBatchKMeans(n_clusters=m, random_state=seed, n_init=1,
                             batch_size=max(1024, 4 * m)).fit(Xs)
        c = km.cluster_centers_
        chosen = np.empty(m, dtype=np.int64)
        cn = np.sum(c ** 2, axis=1)
        for s in range(0, m, 256):
            block = c[s:s + 256]
            d2 = cn[s:s + 256, None] - 2.0 * block @ Xs.T + np.sum(Xs ** 2, axis=1)[None, :]
            chosen[s:s + 256] = np.argmin(d2, axis=1)
        return np.unique(chosen)
    raise ValidationError(f"select_subset: method {method!r} is not one of 'kmeans', 'maximin'.")
