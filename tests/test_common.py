"""scikit-learn's estimator checks, run on several configurations."""

from sklearn.utils.estimator_checks import parametrize_with_checks

from skrpca import RegularizedPCA

ESTIMATORS = [
    RegularizedPCA(),
    RegularizedPCA(n_components=2, mu=0.0),
    RegularizedPCA(n_components=2, mu=10.0, center=False, keep_constants=False),
    RegularizedPCA(n_components=0.9, mu=0.5, whiten=True, random_state=0),
]


@parametrize_with_checks(ESTIMATORS, expected_failed_checks=lambda estimator: {})
def test_sklearn_compatible(estimator, check):
    check(estimator)
