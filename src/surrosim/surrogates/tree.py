"""Regression-tree surrogate: scikit-learn's CART, exported to node arrays, for switching logic.

Not one of the paper's five families.  A gear-shift schedule or a mode flag jumps by a whole
unit on a handful of rows and stays put on all the others; a smooth family averages the jump
away and, once the output is rounded, never switches at all.  A tree's piecewise-constant
leaves reproduce the jump where its thresholds separate the rows that switch.
"""

from __future__ import annotations

from numbers import Integral

import numpy as np
from sklearn.tree import DecisionTreeRegressor
from sklearn.utils._param_validation import Interval

from ._base import Surrogate
from ._fast import eval_tree
from ._spec import LoadCheck

__all__ = ["Tree"]


class Tree(Surrogate):
    """CART regression tree (scikit-learn's ``DecisionTreeRegressor``), multi-output.

    Parameters
    ----------
    max_depth : int or None, default=None
        Deepest split; None grows until ``min_samples_leaf`` or ``max_leaf_nodes`` stop it.
    min_samples_leaf : int, default=5
        Fewest training rows in a leaf: small enough to keep a rare switch in its own leaf,
        large enough not to memorise each row of a smooth output.
    max_leaf_nodes : int or None, default=4096
        Cap on the leaves (best-first growth): bounds the file size; the evaluation cost is
        the depth, not the leaf count.
    random_state : int or None, default=None
        Seed of scikit-learn's feature permutation (it breaks ties between equal splits).

    Attributes
    ----------
    feature_ : ndarray of shape (n_nodes,), int64
        Split feature per node, -1 at leaves.
    threshold_ : ndarray of shape (n_nodes,)
        Split threshold per node, in standardised inputs (go left when ``<=``).
    children_ : ndarray of shape (n_nodes, 2), int64
        Left and right child per node (-1 at leaves).
    value_ : ndarray of shape (n_nodes, n_outputs)
        Mean standardised output of the training rows in each node.
    depth_ : int

    Notes
    -----
    scikit-learn fits in float32 inputs; ``predict`` and the compiled kernel both walk the
    exported float64 arrays, so they agree with each other exactly (and with scikit-learn's
    own ``predict`` except for inputs within float32 rounding of a threshold).

    Examples
    --------
    >>> import numpy as np
    >>> X = np.linspace(0, 1, 101)[:, None]
    >>> m = Tree(min_samples_leaf=1).fit(X, (X[:, 0] > 0.5).astype(float))
    >>> m.predict([[0.49], [0.51]]).round(9).tolist()
    [0.0, 1.0]
    """

    family = "Tree"
    _learned_arrays = ("feature", "threshold", "children", "value")
    _learned_meta = ("depth",)
    _fast_fn = staticmethod(eval_tree)
    _parameter_constraints = {
        **Surrogate._parameter_constraints,
        "max_depth": [Interval(Integral, 1, None, closed="left"), None],
        "min_samples_leaf": [Interval(Integral, 1, None, closed="left")],
        "max_leaf_nodes": [Interval(Integral, 2, None, closed="left"), None],
    }

    def __init__(self, *, max_depth=None, min_samples_leaf=5, max_leaf_nodes=4096, random_state=None):
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_leaf_nodes = max_leaf_nodes
        self.random_state = random_state

    def _fit(self, Xs: np.ndarray, Ys: np.ndarray, seed: int) -> None:
        t = DecisionTreeRegressor(max_depth=self.max_depth, min_samples_leaf=self.min_samples_leaf,
                                  max_leaf_nodes=self.max_leaf_nodes, random_state=seed,
                                  # best-first growth otherwise splits leaves whose impurity is rounding noise
                                  min_impurity_decrease=1e-12).fit(Xs, Ys).tree_
        self.feature_ = np.ascontiguousarray(np.where(t.children_left < 0, -1, t.feature), dtype=np.int64)
        self.threshold_ = np.ascontiguousarray(t.threshold, dtype=np.float64)
        self.children_ = np.ascontiguousarray(np.column_stack([t.children_left, t.children_right]), dtype=np.int64)
        self.value_ = np.ascontiguousarray(t.value.reshape(t.node_count, -1), dtype=np.float64)
        self.depth_ = int(t.max_depth)

    def _check_learned(self, chk: LoadCheck, nf: int, no: int) -> None:
        if not (chk.array("feature", self.feature_, "i", (None,), lo=-1, hi=nf - 1)
                and chk.integer("learned.depth", self.depth_, 0)):
            return
        n = self.feature_.shape[0]
        ok = chk.array("children", self.children_, "i", (n, 2), lo=-1, hi=n - 1)
        chk.array("threshold", self.threshold_, "f", (n,))
        chk.array("value", self.value_, "f", (n, no))
        if n == 0:
            chk.problem("array 'feature' is empty, expected at least the root node")
        if not ok or n == 0:
            return
        # fit numbers a child after its parent: children above the node rule out cycles, and
        # every walk from the root, always moving to a higher node, ends at a leaf
        inner = self.feature_ >= 0
        node = np.arange(n)
        bad = np.flatnonzero(inner & ((self.children_[:, 0] <= node) | (self.children_[:, 1] <= node)))
        if bad.size:
            i = int(bad[0])
            chk.problem(f"array 'children' gives node {i} the children {self.children_[i].tolist()}, expected "
                        f"nodes above {i} (a cycle or a path without a leaf)")
            return
        bad = np.flatnonzero(~inner & np.any(self.children_ != -1, axis=1))
        if bad.size:
            chk.problem(f"array 'children' gives leaf {int(bad[0])} the children "
                        f"{self.children_[int(bad[0])].tolist()}, expected [-1, -1]")
            return
        depth = np.zeros(n, dtype=np.int64)
        for i in np.flatnonzero(inner):
            depth[self.children_[i]] = depth[i] + 1
        if int(depth.max()) != self.depth_:
            chk.problem(f"field 'learned.depth' = {self.depth_}, expected {int(depth.max())} (the deepest leaf)")

    def _predict(self, Xs: np.ndarray) -> np.ndarray:
        node = np.zeros(Xs.shape[0], dtype=np.int64)
        rows = np.arange(Xs.shape[0])
        for _ in range(self.depth_):
            f = self.feature_[node]
            inner = f >= 0
            if not inner.any():
                break
            go_left = Xs[rows, np.where(inner, f, 0)] <= self.threshold_[node]
            node = np.where(inner, np.where(go_left, self.children_[node, 0], self.children_[node, 1]), node)
        return self.value_[node]
