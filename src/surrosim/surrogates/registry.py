"""The family registry: every surrogate family once, with what the rest of surrosim needs of it.

:data:`REGISTRY` maps a family's name to its :class:`Family`: the estimator class, its safe
file kind, whether and in which order it is a default candidate, its CI-budget (quick) and
benchmark settings and its Optuna search space.  Everything else is derived from it: the
surrogate files (:func:`~surrosim.surrogates.save_surrogate`), the inner models a StepMap,
``Symmetric`` or ``Residual`` file may hold, selection by name and its default candidates
(:data:`FAMILY_NAMES`), the study file's ``fit.families`` (:data:`DEFAULT_FAMILIES`,
:data:`QUICK_FAMILIES`), ``fit_vehicle`` and ``bench_latency``.

Adding a family is one edit here, after writing its module (a :class:`Surrogate` subclass):
append a ``Family(...)`` to ``_ENTRIES``.  Never rename a family or its file kind: saved
model files name it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from ._base import Surrogate
from .ann import ANN
from .kriging import Kriging
from .mars import MARS
from .polynomial import Polynomial
from .rbf import RBF
from .tree import Tree

if TYPE_CHECKING:
    import optuna

__all__ = ["Family", "REGISTRY", "FAMILIES", "FAMILY_NAMES", "DEFAULT_FAMILIES", "QUICK_FAMILIES", "KIND_PREFIX"]

#: A surrogate file's kind is this prefix and the family's name (``"surrogate/Polynomial"``).
KIND_PREFIX = "surrogate/"

#: Hyperparameters of one Optuna trial: ``space(trial, n_train, n_features)``.
SearchSpace = Callable[["optuna.Trial", int, int], dict[str, Any]]


@dataclass(frozen=True)
class Family:
    """One surrogate family and what the rest of surrosim needs of it.

    Parameters
    ----------
    cls : type of Surrogate
        The estimator; its ``family`` class attribute is the family's name.
    default : int or None, default=None
        Position among the default candidates of a build (the study file's ``fit.families``
        and ``fit_vehicle``, cheap fits first); None: used only where it is named.
        :data:`FAMILY_NAMES`, the default of ``select``, holds the same families in
        registry order.
    quick : mapping or None, default=None
        Parameters of the family in a quick (CI-budget) build; None: left out of one.
    bench : mapping, default={}
        Parameters of the instance ``surrosim.surrogates.bench.bench_latency`` times.
    space : callable or None, default=None
        Optuna search space, ``space(trial, n_train, n_features) -> params`` (trials after
        the first); None: every trial keeps the family's defaults.
    first_trial : mapping, default={}
        Parameters of trial 0 (the family's own automatic choices when empty).
    """

    cls: type[Surrogate]
    default: int | None = None
    quick: Mapping[str, Any] | None = None
    bench: Mapping[str, Any] = field(default_factory=dict)
    space: SearchSpace | None = None
    first_trial: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("quick", "bench", "first_trial"):   # read-only: the registry is shared
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, MappingProxyType(dict(value)))

    @property
    def name(self) -> str:
        """The family's name (``cls.family``), as files, study files and reports spell it."""
        return self.cls.family

    @property
    def kind(self) -> str:
        """The kind of the family's safe surrogate file (``"surrogate/<name>"``)."""
        return KIND_PREFIX + self.name

    def make(self, **params: Any) -> Surrogate:
        """A new unfitted instance with ``params`` (default: the class defaults)."""
        return self.cls(**params)

    def make_quick(self) -> Surrogate:
        """The unfitted instance of a quick build (:attr:`quick`); its defaults where it has none."""
        return self.cls(**(self.quick or {}))

    def make_bench(self) -> Surrogate:
        """The unfitted instance ``bench_latency`` times (:attr:`bench`)."""
        return self.cls(**self.bench)


# -- search spaces (trials after the first) ----------------------------------------------------
def _polynomial_space(trial: optuna.Trial, n_train: int, n_features: int) -> dict[str, Any]:
    top = max([d for d in range(1, 6) if math.comb(n_features + d, d) <= min(500, n_train - 1)] or [1])
    return {"degree": trial.suggest_int("degree", 1, top),
            "alpha": trial.suggest_float("alpha", 1e-12, 1.0, log=True)}


def _kriging_space(trial: optuna.Trial, n_train: int, n_features: int) -> dict[str, Any]:
    return {"kernel": trial.suggest_categorical("kernel", ["rbf", "matern32", "matern52"]),
            "noise": trial.suggest_categorical("noise", [None, 1e-8, 1e-4, 1e-2])}


def _rbf_space(trial: optuna.Trial, n_train: int, n_features: int) -> dict[str, Any]:
    return {"kernel": trial.suggest_categorical("kernel", ["thin_plate_spline", "cubic"]),
            "smoothing": trial.suggest_float("smoothing", 1e-10, 1.0, log=True)}


def _mars_space(trial: optuna.Trial, n_train: int, n_features: int) -> dict[str, Any]:
    return {"max_degree": trial.suggest_int("max_degree", 1, 3),
            "penalty": trial.suggest_float("penalty", 0.5, 8.0)}


def _ann_space(trial: optuna.Trial, n_train: int, n_features: int) -> dict[str, Any]:
    width = trial.suggest_categorical("width", [8, 16, 32, 64])
    return {"hidden_layer_sizes": (width,) * trial.suggest_int("layers", 1, 2),
            "alpha": trial.suggest_float("alpha", 1e-7, 1e-2, log=True)}


def _tree_space(trial: optuna.Trial, n_train: int, n_features: int) -> dict[str, Any]:
    return {"min_samples_leaf": trial.suggest_int("min_samples_leaf", 1, 100, log=True),
            "max_depth": trial.suggest_int("max_depth", 4, 32, log=True)}


# -- the families -----------------------------------------------------------------------------
# Registry order is the paper's (section 4), then Tree; it is the order of FAMILY_NAMES and of
# the lists in error messages.  `default` orders a build's candidates: cheap fits first.
_ENTRIES = (
    Family(Polynomial, default=0, quick={"degree": 1}, bench={"degree": 3}, space=_polynomial_space),
    Family(Kriging, default=4, quick={"max_points": 200}, bench={"kernel": "rbf"}, space=_kriging_space),
    Family(RBF, default=3, bench={"kernel": "thin_plate_spline", "smoothing": 0.0}, space=_rbf_space),
    Family(MARS, default=1, space=_mars_space),
    Family(ANN, default=2, quick={"hidden_layer_sizes": (16,), "max_iter": 300},
           bench={"hidden_layer_sizes": (32, 32), "max_iter": 300}, space=_ann_space,
           first_trial={"hidden_layer_sizes": (16, 16)}),
    # not one of the paper's five: switching logic (gear, mode flags), chosen only where named
    Family(Tree, space=_tree_space),
)

#: Every family by name, in registry order (read-only).
REGISTRY: Mapping[str, Family] = MappingProxyType({f.name: f for f in _ENTRIES})
#: Family name -> estimator class, in registry order (read-only).
FAMILIES: Mapping[str, type[Surrogate]] = MappingProxyType({f.name: f.cls for f in _ENTRIES})
#: The default candidates of ``select`` / ``select_step_map``: the paper's five, in the paper's order.
FAMILY_NAMES: tuple[str, ...] = tuple(f.name for f in _ENTRIES if f.default is not None)
#: The default candidates of a build (study file ``fit.families``, ``fit_vehicle``), cheap fits first.
DEFAULT_FAMILIES: tuple[str, ...] = tuple(
    f.name for f in sorted((f for f in _ENTRIES if f.default is not None), key=lambda f: f.default))
#: The candidates of a quick (CI-budget) build, in the order of :data:`DEFAULT_FAMILIES`.
QUICK_FAMILIES: tuple[str, ...] = tuple(n for n in DEFAULT_FAMILIES if REGISTRY[n].quick is not None)
