"""Shape-model scorers against direct computations."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import GridSearchCV, GroupKFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer

from skrpca import (
    Laplacian,
    RegularizedPCA,
    RegularizedPCACV,
    explained_variance_score,
    generalization_score,
    log_likelihood_score,
    specificity_score,
)


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    n_features = 40
    mass = rng.uniform(0.5, 1.5, n_features)
    from skrpca import path_laplacian

    laplacian = Laplacian(path_laplacian(n_features).stiffness, mass)
    t = np.linspace(0, 1, n_features)
    X = np.array([np.sin(2 * np.pi * (t - s)) + 0.1 * rng.normal(size=n_features)
                  for s in rng.uniform(size=12)])
    model = RegularizedPCA(5, mu=0.1, laplacian=laplacian).fit(X[:8])
    return model, X[8:], mass


def reconstruction(model, X):
    P = model.components_
    return model.mean_ + ((X - model.mean_) * model.laplacian_.mass) @ P.T @ P


def test_the_log_likelihood_is_the_models_score(fitted):
    model, X, mass = fitted
    # The Gaussian density of the model, written out: covariance P^T diag(v) P plus the
    # noise on the rest, in the A inner product, over the Lebesgue measure of the values.
    P, v, noise = model.components_, model.explained_variance_, model.noise_variance_
    covariance = (P.T * v) @ P + noise * (np.diag(1.0 / mass) - P.T @ P)
    sign, log_det = np.linalg.slogdet(covariance)
    centered = X - model.mean_
    mahalanobis = np.einsum("ij,ij->i", centered @ np.linalg.inv(covariance), centered)
    expected = -0.5 * (X.shape[1] * np.log(2 * np.pi) + log_det + mahalanobis)
    assert sign > 0
    np.testing.assert_allclose(log_likelihood_score(model, X), expected.mean(), rtol=1e-10)
    assert log_likelihood_score(model, X) == model.score(X)
    # A step before the model (a scaling by 2, exact in floating point) is applied.
    shift = FunctionTransformer(lambda Z: Z * 2.0)
    pipeline = make_pipeline(shift, model)
    assert log_likelihood_score(pipeline, X / 2.0) == model.score(X)
    with pytest.raises(TypeError, match="expected a fitted RegularizedPCA"):
        log_likelihood_score(shift, X)


def test_generalization_is_the_mean_weighted_rms_error(fitted):
    model, X, mass = fitted
    errors = np.sqrt(((X - reconstruction(model, X)) ** 2) @ mass / mass.sum())
    assert generalization_score(model, X) == pytest.approx(-errors.mean(), rel=1e-12)


def test_explained_variance_fraction(fitted):
    model, X, mass = fitted
    residual = ((X - reconstruction(model, X)) ** 2) @ mass
    total = ((X - model.mean_) ** 2) @ mass
    assert explained_variance_score(model, X) == pytest.approx(1 - residual.sum() / total.sum())
    complete = RegularizedPCA(40, mu=0.1, laplacian=model.laplacian_).fit(X)
    assert explained_variance_score(complete, X) == pytest.approx(1.0, abs=1e-10)


def test_scores_of_rows_whose_squares_leave_the_float64_range(fitted):
    # Rows 2**500 and 2**-520 times others: their squared norms overflow and underflow,
    # the scores do not. The error scales with the rows, the fraction does not, and the
    # log-likelihood's quadratic part with their square, to -inf past float64's range
    # (a model with no mean, so that the scores are homogeneous in the rows).
    _, X, _ = fitted
    laplacian = fitted[0].laplacian_
    model = RegularizedPCA(2, mu=0.1, laplacian=laplacian, center=False).fit(X)
    rows = X + np.linspace(0.0, 1.0, X.shape[1])  # off the span of the components
    for scale in (2.0**500, 2.0**-520):
        assert generalization_score(model, rows * scale) == pytest.approx(
            scale * generalization_score(model, rows), rel=1e-12)
        assert explained_variance_score(model, rows * scale) == pytest.approx(
            explained_variance_score(model, rows), rel=1e-12)
    at_zero = model.score_samples(np.zeros((1, X.shape[1])))
    quadratic = model.score_samples(rows) - at_zero
    np.testing.assert_allclose(model.score_samples(rows * 2.0**500) - at_zero,
                               quadratic * 2.0**1000, rtol=1e-10)
    assert np.all(model.score_samples(rows * 2.0**1000) == -np.inf)
    # A model in other units scores the rows in those units: its log-density is the
    # first's less n_features log(unit) (the rows' measure), even where the quadratic
    # part in the rows' own units would overflow (a model of nearly rank 3, a rough row).
    rng = np.random.default_rng(1)
    span = rng.normal(size=(3, X.shape[1]))
    data = rng.normal(size=(20, 3)) @ span + 1e-9 * rng.normal(size=(20, X.shape[1]))
    rough = rng.normal(size=(1, 3)) @ span + 1e-2 * rng.normal(size=(1, X.shape[1]))
    kw = dict(n_components=3, mu=0.0, laplacian=laplacian, center=False)
    base = RegularizedPCA(**kw).fit(data).score_samples(rough)
    for unit in (2.0**-500, 2.0**505):
        scaled = RegularizedPCA(**kw).fit(data * unit)
        np.testing.assert_allclose(
            scaled.score_samples(rough * unit) + X.shape[1] * np.log(unit), base, rtol=1e-8)


def test_specificity_near_the_top_of_the_float64_range():
    # A model and rows 2**507 times others: the distances scale with them (their squares
    # would overflow).
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 8)) @ rng.normal(size=(8, 100)) + 3.0
    kwargs = {"n_components": 6, "mu": 0.05, "random_state": 0}
    base = specificity_score(RegularizedPCA(**kwargs).fit(X[:30]), X[30:], n_draws=20)
    unit = 2.0**507
    scaled = RegularizedPCA(**kwargs).fit(X[:30] * unit)
    assert specificity_score(scaled, X[30:] * unit, n_draws=20) / unit == pytest.approx(
        base, rel=1e-12)


def test_specificity_is_the_distance_from_draws_to_the_nearest_row(fitted):
    model, X, mass = fitted
    draws = model.sample(50, random_state=3)
    distances = np.array([[np.sqrt(((d - x) ** 2) @ mass / mass.sum()) for x in X]
                          for d in draws])
    expected = -distances.min(axis=1).mean()
    assert specificity_score(model, X, n_draws=50, random_state=3) == pytest.approx(expected)


def test_scorers_accept_a_pipeline_and_drive_a_grid_search(fitted):
    model, X, _ = fitted
    rng = np.random.default_rng(4)
    data = np.vstack([X + 0.05 * rng.normal(size=X.shape) for _ in range(3)])
    groups = np.repeat(np.arange(3), len(X))
    pipe = make_pipeline(FunctionTransformer(lambda x: 2.0 * x),
                         RegularizedPCA(3, laplacian=model.laplacian_))
    search = GridSearchCV(pipe, {"regularizedpca__mu": [0.01, 1.0]}, cv=GroupKFold(3),
                          scoring={"gen": generalization_score, "ev": explained_variance_score,
                                   "spec": specificity_score}, refit="gen")
    search.fit(data, groups=groups)
    fitted_pipe = search.best_estimator_
    # Each scorer scores the pipeline as its last step on the transformed data.
    for scorer in (generalization_score, explained_variance_score, specificity_score):
        direct = scorer(fitted_pipe[-1], 2.0 * data)
        assert scorer(fitted_pipe, data) == pytest.approx(direct, rel=1e-12)
    assert set(search.cv_results_) >= {"mean_test_gen", "mean_test_ev", "mean_test_spec"}


def test_scorers_score_a_fitted_search_as_its_chosen_model(fitted):
    # As a search's own score() does, so that a nested cross-validation can use them.
    model, X, _ = fitted
    rng = np.random.default_rng(5)
    data = np.vstack([X + 0.05 * rng.normal(size=X.shape) for _ in range(4)])
    groups = np.repeat(np.arange(4), len(X))
    cv = RegularizedPCACV([2, 3], [0.01, 1.0], laplacian=model.laplacian_, cv=GroupKFold(3))
    grid = GridSearchCV(RegularizedPCA(3, laplacian=model.laplacian_), {"mu": [0.01, 1.0]},
                        cv=GroupKFold(3))
    for search in (cv, grid):
        search.fit(data, groups=groups)
        for scorer in (log_likelihood_score, generalization_score, explained_variance_score):
            assert scorer(search, X) == scorer(search.best_estimator_, X)
    assert log_likelihood_score(cv, X) == cv.score(X)
    # A search at the end of a pipeline, too.
    pipe = make_pipeline(FunctionTransformer(lambda x: 2.0 * x), cv).fit(
        data / 2.0, regularizedpcacv__groups=groups)
    assert generalization_score(pipe, X / 2.0) == generalization_score(
        pipe[-1].best_estimator_, X)
    nested = cross_val_score(cv, data, groups=groups, cv=GroupKFold(4),
                             scoring=generalization_score, params={"groups": groups},
                             error_score="raise")
    for score, (train, test) in zip(nested, GroupKFold(4).split(data, groups=groups)):
        inner = RegularizedPCACV([2, 3], [0.01, 1.0], laplacian=model.laplacian_,
                                 cv=GroupKFold(3)).fit(data[train], groups=groups[train])
        assert score == generalization_score(inner.best_estimator_, data[test])
    unrefitted = RegularizedPCACV([2], [0.1], laplacian=model.laplacian_, cv=GroupKFold(3),
                                  refit=False).fit(data, groups=groups)
    with pytest.raises(ValueError, match="refit=False"):
        generalization_score(unrefitted, X)
    # A search not fitted yet is not fitted, as check_is_fitted says of it.
    for search in (clone(cv), clone(grid)):
        with pytest.raises(NotFittedError, match=type(search).__name__):
            generalization_score(search, X)


def test_scorers_reject_other_estimators_and_bad_input(fitted):
    model, X, _ = fitted
    from sklearn.decomposition import PCA

    with pytest.raises(TypeError, match="expected a fitted RegularizedPCA"):
        generalization_score(PCA(2).fit(X), X)
    with pytest.raises(ValueError, match=r"X must have shape \(n_samples, 40\)"):
        specificity_score(model, X[:, :10])
    with pytest.raises(ValueError, match="n_draws must be >= 1"):
        specificity_score(model, X, n_draws=0)
    with pytest.raises(ValueError, match="must be complete"):
        specificity_score(model, np.where(np.eye(len(X), X.shape[1]) > 0, np.nan, X))
    with pytest.raises(ValueError, match="n_samples >= 1"):
        specificity_score(model, X[:0])
    with pytest.raises(TypeError, match="X must be real, got complex"):
        specificity_score(model, X + 1j)


# --- completion ---------------------------------------------------------------------
def test_completion_mask_is_the_breadth_first_patch_of_a_seeded_vertex():
    from skrpca import completion_mask, path_laplacian

    laplacian = path_laplacian(30)
    mask = completion_mask(laplacian, 4, fraction=0.2, random_state=5)
    centers = np.random.default_rng(5).integers(0, 30, size=4)
    for row, center in zip(mask, centers):
        # On a chain the 6 nearest vertices in hops are a run around the center.
        hidden = np.flatnonzero(row)
        assert len(hidden) == 6 and center in hidden
        assert np.all(np.diff(hidden) == 1)
        distance = np.abs(np.arange(30) - center)
        assert distance[hidden].max() <= distance[~row].min()
    np.testing.assert_array_equal(mask, completion_mask(laplacian, 4, fraction=0.2,
                                                        random_state=5))


def test_completion_score_is_the_rms_error_on_the_hidden_patches(fitted):
    from skrpca import completion_mask, completion_score

    model, X, mass = fitted
    X = X[:4]
    for rows_per_shape, covariance in ((1, "exact"), (2, "truncated")):
        mask = completion_mask(model.laplacian_, 4 // rows_per_shape, fraction=0.25,
                               random_state=7)
        hidden = np.repeat(mask, rows_per_shape, axis=0)
        completed = model.complete(np.where(hidden, np.nan, X), covariance=covariance)
        errors = []
        for g, patch in enumerate(mask):
            rows = slice(g * rows_per_shape, (g + 1) * rows_per_shape)
            squared = ((completed[rows] - X[rows]) ** 2)[:, patch] @ mass[patch]
            errors.append(np.sqrt(squared.sum() / mass[patch].sum()))
        score = completion_score(model, X, rows_per_shape=rows_per_shape, fraction=0.25,
                                 random_state=7, covariance=covariance)
        assert score == pytest.approx(-np.mean(errors), rel=1e-12)
        assert score < 0


def test_completion_score_drives_a_grid_search_over_mu(fitted):
    from functools import partial

    from skrpca import completion_score

    model, X, _ = fitted
    rng = np.random.default_rng(8)
    data = np.vstack([X + 0.05 * rng.normal(size=X.shape) for _ in range(3)])
    groups = np.repeat(np.arange(3), len(X))
    scorer = partial(completion_score, fraction=0.2, random_state=1)
    search = GridSearchCV(RegularizedPCA(3, laplacian=model.laplacian_),
                          {"mu": [1e-3, 1e-1, 1e3]}, cv=GroupKFold(3), scoring=scorer)
    search.fit(data, groups=groups)
    scores = search.cv_results_["mean_test_score"]
    # Each candidate's score is the completion score of its fold fits, recomputed here.
    for i, mu in enumerate([1e-3, 1e-1, 1e3]):
        direct = [scorer(RegularizedPCA(3, mu=mu, laplacian=model.laplacian_).fit(
            data[groups != g]), data[groups == g]) for g in range(3)]
        assert scores[i] == pytest.approx(np.mean(direct), rel=1e-10)
    assert search.best_params_["mu"] == [1e-3, 1e-1, 1e3][int(np.argmax(scores))]


def test_completion_score_rejects_bad_input(fitted):
    from skrpca import completion_score

    model, X, _ = fitted
    with pytest.raises(ValueError, match="rows_per_shape=3 must divide the 4 rows"):
        completion_score(model, X[:4], rows_per_shape=3)
    with pytest.raises(ValueError, match="rows_per_shape must be >= 1"):
        completion_score(model, X, rows_per_shape=0)
    for bad in (0.0, 1.0, "0.1"):
        with pytest.raises(ValueError, match=r"fraction must be a number in \(0, 1\)"):
            completion_score(model, X, fraction=bad)
    with pytest.raises(ValueError, match="must be complete"):
        completion_score(model, np.where(np.eye(len(X), X.shape[1]) > 0, np.nan, X))
    with pytest.raises(ValueError, match=r"X must have shape \(n_samples, 40\)"):
        completion_score(model, X[:, :10])
    with pytest.raises(TypeError, match="X must be real, got complex"):
        completion_score(model, X + 1j)
    from skrpca import completion_mask

    laplacian = model.laplacian_
    for bad in (-1, 2, np.nan, True):
        with pytest.raises(ValueError, match=r"fraction must be a number in \(0, 1\)"):
            completion_mask(laplacian, 2, fraction=bad)
    with pytest.raises(ValueError, match="n_groups must be >= 0"):
        completion_mask(laplacian, -1)
    with pytest.raises(TypeError, match="laplacian must be a Laplacian"):
        completion_mask(np.eye(3), 1)


def test_completion_score_of_a_model_fitted_on_a_data_frame_does_not_warn(fitted):
    pd = pytest.importorskip("pandas")
    import warnings

    from skrpca import completion_score

    model, X, _ = fitted
    columns = [f"v{i}" for i in range(X.shape[1])]
    named = RegularizedPCA(3, mu=0.1, laplacian=model.laplacian_).fit(
        pd.DataFrame(X, columns=columns))
    plain = RegularizedPCA(3, mu=0.1, laplacian=model.laplacian_).fit(X)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        score = completion_score(named, pd.DataFrame(X, columns=columns))
    assert score == completion_score(plain, X)
    # Columns in another order are refused, as transform refuses them.
    shuffled = pd.DataFrame(X, columns=columns)[columns[::-1]]
    for scorer in (completion_score, specificity_score):
        with pytest.raises(ValueError, match="feature names should match"):
            scorer(named, shuffled)


@pytest.mark.parametrize("covariance", ["exact", "truncated"])
def test_completion_score_in_regularized_pca_cv_equals_its_direct_folds(fitted, covariance):
    from functools import partial

    from skrpca import RegularizedPCACV, completion_score

    model, X, _ = fitted
    rng = np.random.default_rng(9)
    data = np.vstack([X + 0.05 * rng.normal(size=X.shape) for _ in range(3)])
    groups = np.repeat(np.arange(3), len(X))
    scorer = partial(completion_score, fraction=0.2, covariance=covariance)
    search = RegularizedPCACV((3,), (1e-2, 1.0), laplacian=model.laplacian_, cv=GroupKFold(3),
                              scoring=scorer).fit(data, groups=groups)
    for i, mu in enumerate((1e-2, 1.0)):
        direct = [scorer(RegularizedPCA(3, mu=mu, laplacian=model.laplacian_).fit(
            data[groups != g]), data[groups == g]) for g in range(3)]
        assert search.cv_results_["mean_test_score"][i] == pytest.approx(np.mean(direct),
                                                                         rel=1e-6)
