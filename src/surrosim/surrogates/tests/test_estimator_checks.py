"""scikit-learn's estimator contract on every family (``parametrize_with_checks``).

Kriging (fixed kernel, at most 60 points: the subset path is then exercised too) and ANN
(fixed size) are configured so the ~50 checks stay fast; the selection code paths they skip
are covered in ``test_families.py``.  ``EXPECTED_FAILED`` is empty: every check applies and
passes (scikit-learn itself skips its array-API checks unless SCIPY_ARRAY_API is set).
"""

from __future__ import annotations

from sklearn.utils.estimator_checks import parametrize_with_checks

from surrosim.surrogates import ANN, MARS, RBF, Kriging, Polynomial, Tree

ESTIMATORS = [
    Polynomial(),
    Kriging(kernel="rbf", max_points=60),
    RBF(),
    MARS(),
    ANN(hidden_layer_sizes=(8,), max_iter=200),
    Tree(),
]

# Every check that cannot apply, with its reason; none is skipped silently.
EXPECTED_FAILED: dict[str, dict[str, str]] = {}


def expected_failed_checks(est) -> dict[str, str]:
    return EXPECTED_FAILED.get(type(est).__name__, {})


@parametrize_with_checks(ESTIMATORS, expected_failed_checks=expected_failed_checks)
def test_sklearn_estimator_contract(estimator, check):
    check(estimator)
