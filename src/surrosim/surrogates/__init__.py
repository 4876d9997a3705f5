"""The paper's five metamodel families as scikit-learn regressors with compiled fast paths.

Polynomial, Kriging, RBF, MARS and ANN (paper section 4 and 5.4), and Tree for switching
logic, share one base
(:class:`Surrogate`): validation and scaling once, learned state exported to named arrays,
a Numba single-sample evaluator and safe JSON + NumPy files built from those arrays.
The families are listed once, in :data:`REGISTRY` (:mod:`.registry`).
"""

import importlib
from typing import Any

from ._base import Surrogate
from ._fast import (
    FastEvaluator,
    eval_ann,
    eval_kriging,
    eval_mars,
    eval_polynomial,
    eval_rbf,
    eval_tree,
)
from ._subset import select_subset
from .ann import ANN
from .files import load_surrogate, save_surrogate
from .kriging import Kriging
from .mars import MARS
from .polynomial import Polynomial
from .rbf import RBF
from .registry import DEFAULT_FAMILIES, FAMILIES, FAMILY_NAMES, QUICK_FAMILIES, REGISTRY, Family
from .residual import Residual
from .step_map import (
    StepMap,
    StepMapEvaluator,
    as_trajectories,
    lagged_matrix,
    load_step_map,
    save_step_map,
)
from .symmetric import Symmetric
from .tree import Tree

#: Imported on first use: the model selection pulls in Optuna and the cross-validation, which
#: loading and running a fitted model (every real-time start) never needs.
_LAZY = {**dict.fromkeys(("Candidate", "SelectionReport", "grouped_folds", "measure_latency",
                          "percentage_relative_error", "select", "select_step_map"), ".selection"),
         **dict.fromkeys(("STORAGE_FORMS", "TrialSeededSampler", "check_storage_url", "open_storage"), ".studies")}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "Surrogate", "Polynomial", "Kriging", "RBF", "MARS", "ANN", "FAMILIES",
    "FastEvaluator", "eval_polynomial", "eval_kriging", "eval_rbf", "eval_mars", "eval_ann",
    "save_surrogate", "load_surrogate", "select_subset",
    "StepMap", "StepMapEvaluator", "lagged_matrix", "as_trajectories", "save_step_map", "load_step_map",
    "select", "select_step_map", "SelectionReport", "Candidate", "grouped_folds", "percentage_relative_error",
    "measure_latency", "FAMILY_NAMES", "Symmetric", "Tree", "Residual", "eval_tree",
    "REGISTRY", "Family", "DEFAULT_FAMILIES", "QUICK_FAMILIES",
    "check_storage_url", "open_storage", "TrialSeededSampler", "STORAGE_FORMS",
]
