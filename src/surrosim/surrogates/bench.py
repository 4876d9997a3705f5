"""Single-sample latency of each family's compiled fast path against its library ``predict``.

A benchmark, not a test: numbers depend on the machine and its load; every call is timed by
the one timer of the benchmarks (``surrosim.evaluate.time_calls``).  The library model is
rebuilt from the same data or the same learned values (scikit-learn pipeline, GP, MLP, tree; scipy
``RBFInterpolator``; pyearth ``Earth``), so each row compares the same maths.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from .._checks import did_you_mean
from .._timing import latency, time_calls
from ..errors import ValidationError
from ._base import Surrogate
from .ann import unpack_weights
from .registry import REGISTRY

__all__ = ["bench_latency"]


def _library(name: str, m: Surrogate, Xs: np.ndarray, Ys: np.ndarray):
    """A fitted library model equivalent to ``m`` and a function predicting one scaled row (None: no equivalent)."""
    if name == "Polynomial":
        from sklearn.linear_model import Ridge
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import PolynomialFeatures, StandardScaler
        lib = make_pipeline(StandardScaler(), PolynomialFeatures(m.degree_),
                            Ridge(alpha=max(m.alpha_, 1e-12))).fit(Xs, Ys)
    elif name == "Kriging":
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF as K
        from sklearn.gaussian_process.kernels import ConstantKernel
        Xc = m.centers_ * m.length_scale_
        lib = GaussianProcessRegressor(ConstantKernel(m.kernel_params_[1]) * K(m.length_scale_),
                                       alpha=max(m.kernel_params_[2], 1e-10), optimizer=None)
        lib.fit(Xc, m._predict(Xc))
    elif name == "RBF":
        from scipy.interpolate import RBFInterpolator
        lib = RBFInterpolator(m.centers_, m._predict(m.centers_), kernel=m.kernel_)
        return lambda x: lib(x[None, :])
    elif name == "MARS":
        from pyearth import Earth
        libs = [Earth(max_degree=m.max_degree).fit(Xs, Ys[:, k]) for k in range(Ys.shape[1])]
        return lambda x: [e.predict(x[None, :]) for e in libs]
    elif name == "ANN":
        from sklearn.neural_network import MLPRegressor
        lib = MLPRegressor(hidden_layer_sizes=tuple(m.hidden_layer_sizes_), activation="tanh",
                           max_iter=1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lib.fit(Xs[:20], Ys[:20])
        layers = unpack_weights(m.weights_, m.layout_)
        lib.coefs_ = [W.copy() for W, _ in layers]
        lib.intercepts_ = [b.copy() for _, b in layers]
    elif name == "Tree":
        from sklearn.tree import DecisionTreeRegressor
        lib = DecisionTreeRegressor(max_depth=m.max_depth, min_samples_leaf=m.min_samples_leaf,
                                    max_leaf_nodes=m.max_leaf_nodes, random_state=m.random_state).fit(Xs, Ys)
    else:
        return None
    return lambda x: lib.predict(x[None, :])


def bench_latency(families: Sequence[str] | None = None, n_features: int = 6,
                  n_points: int = 500, n_outputs: int = 4, repeats: int = 2000,
                  seed: int = 0) -> list[dict]:
    """Median and p99 single-sample latency (µs) of fast path, ``predict`` and library call.

    Parameters
    ----------
    families : sequence of str or None, default=None
        Registered families (``surrosim.surrogates.REGISTRY``: "Polynomial", "Kriging",
        "RBF", "MARS", "ANN", "Tree"), each with its ``Family.bench`` parameters; None or
        empty: all.
    n_features, n_points, n_outputs : int, default=6, 500, 4
        Size of the smooth synthetic training set (seeded).
    repeats : int, default=2000
        Timed single-sample calls per path.
    seed : int, default=0

    Returns
    -------
    rows : list of dict
        One per family: ``family``, ``fast_median_us``, ``fast_p99_us``,
        ``predict_median_us``, ``predict_p99_us``, ``library_median_us``,
        ``library_p99_us``, ``max_rel_diff`` (fast path against ``predict``).  The library
        times are None for a family with no library equivalent here.

    Raises
    ------
    ValidationError
        If ``families`` names an unregistered family.
    """
    names = list(families) if families else list(REGISTRY)
    bad = [f"{n!r}{did_you_mean(str(n), REGISTRY)}" for n in names if n not in REGISTRY]
    if bad:
        raise ValidationError(f"bench_latency: families {', '.join(bad)} are not registered; expected some of {list(REGISTRY)}.")
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n_points, n_features))
    W = rng.normal(size=(n_features, n_outputs))
    Y = np.sin(X @ W) + 0.5 * (X ** 2) @ rng.normal(size=(n_features, n_outputs))
    xs = np.ascontiguousarray(rng.uniform(-1, 1, (256, n_features)))
    rows = []
    for name in names:
        m = REGISTRY[name].make_bench().fit(X, Y)
        ev = m.fast_evaluator()
        P = m.predict(xs)
        F = np.array([ev(x).copy() for x in xs])
        Xs = (X - m.x_mean_) / m.x_scale_
        Ys = (Y - m.y_mean_) / m.y_scale_
        lib = _library(name, m, Xs, Ys)
        xss = np.ascontiguousarray((xs - m.x_mean_) / m.x_scale_)
        row = {"family": name,
               "max_rel_diff": float(np.max(np.abs(F - P)) / np.max(np.abs(P)))}
        for key, call, pts in (("fast", ev, xs), ("predict", lambda x, m=m: m.predict(x[None, :]), xs),
                               ("library", lib, xss)):
            if call is None:
                row[f"{key}_median_us"] = row[f"{key}_p99_us"] = None
                continue
            t = latency(time_calls(call, pts, n=repeats, warmup=50))
            row[f"{key}_median_us"], row[f"{key}_p99_us"] = t.median_us, t.p99_us
        rows.append(row)
    return rows
