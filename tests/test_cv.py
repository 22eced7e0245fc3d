"""RegularizedPCACV against GridSearchCV over RegularizedPCA."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.model_selection import GridSearchCV, GroupKFold, KFold

from skrpca import (
    RegularizedPCA,
    RegularizedPCACV,
    cotangent_laplacian,
    generalization_score,
    path_laplacian,
    pose_groups,
    poses_to_samples,
)
from skrpca.datasets import load_tosca_horse


def grid_search(laplacian, mus, ns, cv, X, groups=None, scoring=None, **params):
    search = GridSearchCV(RegularizedPCA(laplacian=laplacian, random_state=0, **params),
                          {"mu": list(mus), "n_components": list(ns)}, cv=cv,
                          scoring=scoring)
    return search.fit(X, groups=groups)


def assert_same_search(fast, slow, key="score"):
    np.testing.assert_allclose(fast.cv_results_[f"mean_test_{key}"],
                               slow.cv_results_[f"mean_test_{key}"], rtol=1e-6)
    assert fast.cv_results_["params"] == slow.cv_results_["params"]
    assert fast.best_index_ == slow.best_index_
    assert fast.best_params_ == slow.best_params_


def test_matches_grid_search_on_the_tosca_horse():
    horse = load_tosca_horse()
    X = poses_to_samples(horse.vertices)
    groups = pose_groups(len(horse.vertices))
    laplacian = cotangent_laplacian((horse.vertices[0], horse.faces))
    mus, ns = (1e-3, 0.1, 10.0), (10, 30)
    fast = RegularizedPCACV(ns, mus, laplacian=laplacian, center=False, cv=GroupKFold(4),
                            random_state=0).fit(X, groups=groups)
    slow = grid_search(laplacian, mus, ns, GroupKFold(4), X, groups, center=False)
    assert fast.solver_ == "krylov"
    assert_same_search(fast, slow)
    best, reference = fast.best_estimator_, slow.best_estimator_
    overlap = best.components_ @ (laplacian.mass[:, None] * reference.components_.T)
    np.testing.assert_allclose(np.abs(np.diag(overlap)), 1.0, atol=1e-6)
    np.testing.assert_allclose(fast.transform(X), np.sign(np.diag(overlap)) *
                               slow.best_estimator_.transform(X), rtol=1e-5, atol=1e-8)


def mirrored_mesh(nx=41, ny=31):
    """A bumped rectangle, mirror-symmetric in x (x -> -x maps vertex i to mirror[i])."""
    x, y = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(0, 0.77, ny))
    z = 0.2 * np.exp(-(x**2 + (y - 0.4) ** 2) / 0.1)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    index = np.arange(nx * ny).reshape(ny, nx)
    faces = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a, b, c, d = index[j, i], index[j, i + 1], index[j + 1, i], index[j + 1, i + 1]
            # Diagonals that mirror each other on the two halves.
            faces += [[a, b, d], [a, d, c]] if i < (nx - 1) // 2 else [[a, b, c], [b, d, c]]
    mirror = index[:, ::-1].ravel()
    return V, np.array(faces), mirror


@pytest.mark.parametrize("scoring", [None, generalization_score])
def test_matches_grid_search_with_mirror_symmetric_data(scoring):
    V, F, mirror = mirrored_mesh()
    laplacian = cotangent_laplacian((V, F))
    np.testing.assert_allclose(laplacian.mass, laplacian.mass[mirror])
    rng = np.random.default_rng(0)
    r = np.hypot(V[:, 0], V[:, 1] - 0.4)
    X = np.array([np.cos(k * r) * rng.normal() + rng.normal() * V[:, 1] ** 2
                  for k in rng.uniform(1, 8, size=9)])
    np.testing.assert_allclose(X, X[:, mirror])  # every sample symmetric
    mus, ns = (1e-3, 1.0, 100.0), (5, 15)
    fast = RegularizedPCACV(ns, mus, laplacian=laplacian, cv=KFold(3), scoring=scoring,
                            random_state=0).fit(X)
    slow = grid_search(laplacian, mus, ns, KFold(3), X, scoring=scoring)
    assert fast.solver_ == "krylov"
    assert_same_search(fast, slow)
    if scoring is not None:
        return
    # At large mu the basis holds antisymmetric modes no symmetric sample has.
    model = RegularizedPCACV((15,), (100.0,), laplacian=laplacian, cv=KFold(3),
                             random_state=0).fit(X)
    odd = np.abs(model.components_ + model.components_[:, mirror]).max(axis=1) < 1e-6
    assert odd.any()


@pytest.mark.parametrize("keep_constants", [True, False])
@pytest.mark.parametrize("center", [True, False])
def test_matches_grid_search_with_every_solver(keep_constants, center):
    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 80)
    X = np.array([np.sin(2 * np.pi * (t - s)) + 0.5 for s in rng.uniform(size=10)])
    X += 0.05 * rng.normal(size=X.shape)
    params = dict(keep_constants=keep_constants, center=center)
    mus, ns = (0.0, 0.01, 1.0), (2, 12)
    for solver in ["auto", "lanczos", "arpack", "krylov"]:
        fast = RegularizedPCACV(ns, mus, cv=3, solver=solver, random_state=0, **params).fit(X)
        assert fast.solver_ == ("dense" if solver == "auto" else solver)
        assert_same_search(fast, grid_search(None, mus, ns, 3, X, **params))


def test_cv_results_read_like_grid_search():
    pd = pytest.importorskip("pandas")
    X = np.random.default_rng(2).normal(size=(12, 40))
    fast = RegularizedPCACV((2, 5), (0.0, 1.0), cv=3).fit(X)
    slow = grid_search(None, (0.0, 1.0), (2, 5), 3, X)
    assert set(fast.cv_results_) == set(slow.cv_results_)
    assert list(pd.DataFrame(fast.cv_results_).columns) == sorted(
        pd.DataFrame(slow.cv_results_).columns, key=list(fast.cv_results_).index)
    np.testing.assert_array_equal(fast.cv_results_["rank_test_score"],
                                  slow.cv_results_["rank_test_score"])
    assert fast.n_splits_ == 3
    assert fast.mu_ == fast.best_params_["mu"]
    assert fast.n_components_ == fast.best_params_["n_components"]
    assert fast.best_score_ == fast.cv_results_["mean_test_score"][fast.best_index_]


def test_scorers_and_several_metrics():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(12, 40)) + np.sin(np.linspace(0, 3, 40))
    mus, ns = (0.0, 0.3), (3, 6)
    scoring = {"gen": generalization_score, "neg": lambda est, X: -est.score(X)}
    fast = RegularizedPCACV(ns, mus, cv=3, scoring=scoring, refit="neg").fit(X)
    slow = GridSearchCV(RegularizedPCA(random_state=0), {"mu": list(mus), "n_components":
                        list(ns)}, cv=3, scoring=scoring, refit="neg").fit(X)
    for key in scoring:
        np.testing.assert_allclose(fast.cv_results_[f"mean_test_{key}"],
                                   slow.cv_results_[f"mean_test_{key}"], rtol=1e-6)
    assert fast.best_params_ == slow.best_params_
    one = RegularizedPCACV(ns, mus, cv=3, scoring=generalization_score).fit(X)
    assert_same_search(one, grid_search(None, mus, ns, 3, X, scoring=generalization_score))
    with pytest.raises(ValueError, match="refit must be False or one of"):
        RegularizedPCACV(ns, mus, cv=3, scoring=scoring).fit(X)


def test_without_refit_there_is_no_model():
    X = np.random.default_rng(4).normal(size=(9, 30))
    search = RegularizedPCACV((2, 3), (0.1,), cv=3, refit=False).fit(X)
    assert search.best_params_["n_components"] in (2, 3)
    assert not hasattr(search, "best_estimator_")
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError):
        search.transform(X)


def test_the_chosen_model_transforms_like_regularized_pca():
    X = np.random.default_rng(5).normal(size=(10, 30))
    search = RegularizedPCACV((2, 4), (0.0, 0.5), cv=2).fit(X)
    model = search.best_estimator_
    assert isinstance(model, RegularizedPCA) and model.get_params()["mu"] == search.mu_
    np.testing.assert_array_equal(search.transform(X), model.transform(X))
    np.testing.assert_array_equal(search.inverse_transform(search.transform(X)),
                                  model.inverse_transform(model.transform(X)))
    assert search.score(X) == model.score(X)
    np.testing.assert_array_equal(search.components_, model.components_)
    assert list(search.get_feature_names_out()) == [
        f"regularizedpcacv{i}" for i in range(search.n_components_)]
    assert clone(search).get_params()["mus"] == (0.0, 0.5)


@pytest.mark.parametrize("params, error, match", [
    (dict(n_components=()), TypeError, "n_components must be a non-empty sequence of int"),
    (dict(n_components=(2.5,)), TypeError, "n_components must be a non-empty sequence of int"),
    (dict(n_components=(0, 2)), ValueError, "between 1 and n_features=30"),
    (dict(n_components=(31,)), ValueError, "between 1 and n_features=30"),
    (dict(mus=()), ValueError, "mus must be a non-empty sequence"),
    (dict(mus=(-1.0,)), ValueError, "mus must be a non-empty sequence"),
    (dict(mus=(np.nan,)), ValueError, "mus must be a non-empty sequence"),
])
def test_bad_grids_are_refused(params, error, match):
    X = np.random.default_rng(6).normal(size=(9, 30))
    with pytest.raises(error, match=match):
        RegularizedPCACV(**{"n_components": (2,), "mus": (0.1,), **params}).fit(X)


def test_a_laplacian_of_another_size_is_refused():
    X = np.random.default_rng(7).normal(size=(9, 30))
    with pytest.raises(ValueError, match="the laplacian has 31 vertices"):
        RegularizedPCACV((2,), (0.1,), laplacian=path_laplacian(31)).fit(X)


def test_verbose_prints_the_stages(capsys):
    X = np.random.default_rng(8).normal(size=(9, 30))
    RegularizedPCACV((2, 3), (0.0, 0.1), cv=3, verbose=2).fit(X)
    out = capsys.readouterr().out
    for stage in ["factorization", "lambda_1", "set-up (dense)", "fold 2, mu = 0.1",
                  "3 folds x 2 mu x 2 n_components", "refit"]:
        assert f"[RegularizedPCACV] {stage}" in out


def test_the_chosen_model_completes_and_samples():
    X = np.random.default_rng(9).normal(size=(10, 30))
    search = RegularizedPCACV((2, 4), (0.0, 0.5), cv=2, random_state=0).fit(X)
    partial = X[:2].copy()
    partial[:, :5] = np.nan
    np.testing.assert_array_equal(search.complete(partial),
                                  search.best_estimator_.complete(partial))
    np.testing.assert_array_equal(search.sample(3, random_state=0),
                                  search.best_estimator_.sample(3, random_state=0))
    assert search.noise_variance_ == search.best_estimator_.noise_variance_
