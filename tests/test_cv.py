"""RegularizedPCACV against GridSearchCV over RegularizedPCA."""

import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import GridSearchCV, GroupKFold, KFold

from skrpca import (
    RegularizedPCA,
    RegularizedPCACV,
    cotangent_laplacian,
    generalization_score,
    log_likelihood_score,
    mu_between_scores,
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
    for name in ("param_mu", "param_n_components"):
        assert fast.cv_results_[name].dtype == slow.cv_results_[name].dtype
        np.testing.assert_array_equal(fast.cv_results_[name], slow.cv_results_[name])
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
    with pytest.raises(ValueError, match="refit must be False, a callable or one of"):
        RegularizedPCACV(ns, mus, cv=3, scoring=scoring).fit(X)
    # A dict's names are known before the grid: refused before any solve, as
    # GridSearchCV does.
    operator = path_laplacian(40)
    for refit in (True, "other"):
        with pytest.raises(ValueError, match="refit must be False, a callable or one of"):
            RegularizedPCACV(ns, mus, cv=3, scoring=scoring, refit=refit,
                             laplacian=operator).fit(X)
        assert operator._cache == {}
    # A dict of one scorer, and a callable that returns a dict of one, are named
    # scores too, chosen from by name.
    for named in ({"gen": generalization_score},
                  lambda est, X: {"gen": generalization_score(est, X)}):
        fast = RegularizedPCACV(ns, mus, cv=3, scoring=named, refit="gen").fit(X)
        slow = GridSearchCV(RegularizedPCA(random_state=0), {"mu": list(mus), "n_components":
                            list(ns)}, cv=3, scoring=named, refit="gen").fit(X)
        assert_same_search(fast, slow, key="gen")
        assert fast.best_score_ == pytest.approx(slow.best_score_, rel=1e-6)
        with pytest.raises(ValueError, match="refit must be False, a callable or one of"):
            RegularizedPCACV(ns, mus, cv=3, scoring=named).fit(X)
        assert not hasattr(RegularizedPCACV(ns, mus, cv=3, scoring=named, refit=False)
                           .fit(X), "best_index_")


def test_a_scorer_of_a_dict_that_returns_a_dict_is_refused_as_in_grid_search():
    # Only a callable that is the whole scoring names its metrics; in a dict, each
    # scorer gives one number (GridSearchCV refuses the dict too).
    X = np.random.default_rng(3).normal(size=(12, 40))

    def several(estimator, X):
        return {"a": generalization_score(estimator, X), "b": estimator.score(X)}

    for scoring in ({"multi": several}, {"ll": log_likelihood_score, "multi": several}):
        with pytest.raises(TypeError, match="scorer 'multi' must return a number"):
            RegularizedPCACV((2, 3), (0.1,), cv=3, scoring=scoring, refit=False).fit(X)
        with pytest.raises(ValueError, match="scoring must return a number"):
            GridSearchCV(RegularizedPCA(), {"mu": [0.1], "n_components": [2, 3]}, cv=3,
                         scoring=scoring, refit=False, error_score="raise").fit(X)


def test_y_goes_to_the_splitter_and_the_scorers_as_in_grid_search():
    from sklearn.model_selection import StratifiedKFold

    rng = np.random.default_rng(9)
    X = rng.normal(size=(12, 40)) + np.sin(np.linspace(0, 3, 40))
    # A stratified splitter needs y (it failed on None).
    labels = np.repeat([0, 1], 6)
    cv = StratifiedKFold(3)
    fast = RegularizedPCACV((2, 4), (0.1, 1.0), cv=cv).fit(X, labels)
    slow = GridSearchCV(RegularizedPCA(random_state=0), {"mu": [0.1, 1.0],
                        "n_components": [2, 4]}, cv=cv).fit(X, labels)
    assert_same_search(fast, slow)
    # Each scorer call gets the held-out rows' own y: here the rows' indices.
    y = np.arange(12)
    matched = []

    def scorer(estimator, X_test, y_test=None):
        matched.append(np.array_equal(X_test, X[y_test]))
        return generalization_score(estimator, X_test)

    search = RegularizedPCACV((2, 4), (0.1, 1.0), cv=KFold(3, shuffle=True, random_state=0),
                              scoring={"gen": scorer}, refit="gen").fit(X, y)
    assert len(matched) == 3 * 2 * 2 and all(matched)
    # score(X, y) passes y on too, as GridSearchCV.score does.
    matched.clear()
    search.score(X[5:9], y[5:9])
    assert matched == [True]
    with pytest.raises(ValueError, match="inconsistent numbers of samples"):
        RegularizedPCACV((2,), (0.1,), cv=cv).fit(X, labels[:-1])


def test_scorers_see_a_data_frame_and_a_sparse_y_as_in_grid_search():
    pd = pytest.importorskip("pandas")
    import scipy.sparse

    rng = np.random.default_rng(10)
    frame = pd.DataFrame(rng.normal(size=(12, 40)), columns=[f"v{i}" for i in range(40)])
    seen = []

    def scorer(estimator, X, y=None):
        seen.append((type(X).__name__, list(X.columns) == list(frame.columns),
                     list(estimator.feature_names_in_) == list(frame.columns)))
        return generalization_score(estimator, X)

    grid = {"mu": [0.1, 1.0], "n_components": [2, 4]}
    RegularizedPCACV((2, 4), (0.1, 1.0), cv=3, scoring=scorer).fit(frame)
    fast, seen[:] = list(seen), []
    GridSearchCV(RegularizedPCA(), grid, cv=3, scoring=scorer).fit(frame)
    assert set(fast) == set(seen) == {("DataFrame", True, True)}
    # A y in a sparse format without row indexing is read as CSR, as GridSearchCV does.
    y = scipy.sparse.coo_matrix(np.arange(12.0)[:, None])

    def with_y(estimator, X, y):
        return generalization_score(estimator, X) + 0.01 * float(y.sum())

    fast = RegularizedPCACV((2, 4), (0.1, 1.0), cv=3, scoring=with_y).fit(frame, y)
    slow = GridSearchCV(RegularizedPCA(random_state=0), grid, cv=3, scoring=with_y).fit(frame, y)
    assert_same_search(fast, slow)


def test_scorers_of_a_dask_data_frame_see_its_rows():
    pd = pytest.importorskip("pandas")
    dd = pytest.importorskip("dask.dataframe")
    frame = pd.DataFrame(np.random.default_rng(10).normal(size=(12, 40)),
                         columns=[f"v{i}" for i in range(40)])

    def scorer(estimator, X, y=None):
        return generalization_score(estimator, X)

    fast = RegularizedPCACV((2, 4), (0.1, 1.0), cv=3, scoring=scorer).fit(
        dd.from_pandas(frame, npartitions=2))
    slow = RegularizedPCACV((2, 4), (0.1, 1.0), cv=3, scoring=scorer).fit(frame)
    np.testing.assert_array_equal(fast.cv_results_["mean_test_score"],
                                  slow.cv_results_["mean_test_score"])


def test_integer_mus_stay_integers_as_in_grid_search():
    X = np.random.default_rng(2).normal(size=(12, 40))
    fast = RegularizedPCACV((2, 5), [0, 1], cv=3).fit(X)
    slow = grid_search(None, [0, 1], (2, 5), 3, X)
    assert fast.cv_results_["param_mu"].dtype == slow.cv_results_["param_mu"].dtype
    assert fast.cv_results_["params"] == slow.cv_results_["params"]
    assert [type(p["mu"]) for p in fast.cv_results_["params"]] == [
        type(p["mu"]) for p in slow.cv_results_["params"]]
    assert type(fast.best_params_["mu"]) is type(slow.best_params_["mu"])
    # numpy's integers keep their own type and dtype.
    mus = np.array([0, 1], dtype=np.uint8)
    fast = RegularizedPCACV((2, 5), mus, cv=3).fit(X)
    slow = grid_search(None, mus, (2, 5), 3, X)
    assert fast.cv_results_["param_mu"].dtype == slow.cv_results_["param_mu"].dtype == np.uint8
    assert type(fast.best_params_["mu"]) is type(slow.best_params_["mu"]) is np.uint8


def test_refit_attributes_as_in_grid_search():
    X = np.random.default_rng(2).normal(size=(12, 40))
    for scoring, multimetric in ((None, False), (generalization_score, False),
                                 ({"gen": generalization_score}, True)):
        refit = "gen" if multimetric else True
        fast = RegularizedPCACV((2, 5), (0.1,), cv=3, scoring=scoring, refit=refit).fit(X)
        slow = GridSearchCV(RegularizedPCA(), {"mu": [0.1], "n_components": [2, 5]}, cv=3,
                            scoring=scoring, refit=refit).fit(X)
        assert fast.multimetric_ is slow.multimetric_ is multimetric
        assert fast.refit_time_ > 0 and slow.refit_time_ > 0
        expected = log_likelihood_score if scoring is None else scoring
        assert fast.scorer_ == expected
        if not multimetric:  # scores as GridSearchCV's scorer_
            assert fast.scorer_(fast.best_estimator_, X) == pytest.approx(
                slow.scorer_(slow.best_estimator_, X), rel=1e-6)
    # A callable that returns a dict names its scores, even one named "score".
    for refit in ("score", True):
        named = (lambda est, X: {"score": generalization_score(est, X)})
        make = [lambda: RegularizedPCACV((2, 5), (0.1,), cv=3, scoring=named, refit=refit),
                lambda: GridSearchCV(RegularizedPCA(), {"mu": [0.1], "n_components": [2, 5]},
                                     cv=3, scoring=named, refit=refit)]
        if refit is True:
            with pytest.raises(ValueError, match="refit must be"):
                make[0]().fit(X)
            with pytest.raises(ValueError, match="refit must be"):
                make[1]().fit(X)
        else:
            fast, slow = make[0]().fit(X), make[1]().fit(X)
            assert fast.multimetric_ is slow.multimetric_ is True
            assert_same_search(fast, slow)
    # Chosen by a callable among named scores, the score is the model's own, whatever
    # the names (GridSearchCV's score has no named score to give there).
    for names in (("score",), ("a", "b")):
        search = RegularizedPCACV((2, 5), (0.1,), cv=3, refit=lambda results: 0, scoring=(
            lambda est, X, names=names: {k: generalization_score(est, X) for k in names}))
        search.fit(X)
        assert search.score(X) == search.best_estimator_.score(X)
    # numpy's False is False: no refit, as in GridSearchCV.
    fast = RegularizedPCACV((2, 5), (0.1,), cv=3, refit=np.False_).fit(X)
    assert not hasattr(fast, "best_estimator_") and not hasattr(fast, "refit_time_")
    fast = RegularizedPCACV((2, 5), (0.1,), cv=3, scoring={"gen": generalization_score},
                            refit=np.False_).fit(X)
    assert not hasattr(fast, "best_index_")


def test_the_likelihood_and_the_error_in_a_dict_match_grid_search():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(12, 40)) + np.sin(np.linspace(0, 3, 40))
    mus, ns = (0.0, 0.3, 3.0), (3, 6)
    scoring = {"likelihood": log_likelihood_score, "reconstruction": generalization_score,
               "minus": lambda estimator, X: -estimator.score(X)}
    fast = RegularizedPCACV(ns, mus, cv=3, scoring=scoring, refit=False).fit(X)
    slow = GridSearchCV(RegularizedPCA(random_state=0), {"mu": list(mus), "n_components":
                        list(ns)}, cv=3, scoring=scoring, refit=False).fit(X)
    for key in scoring:
        np.testing.assert_allclose(fast.cv_results_[f"mean_test_{key}"],
                                   slow.cv_results_[f"mean_test_{key}"], rtol=1e-6)
    default = RegularizedPCACV(ns, mus, cv=3).fit(X)
    np.testing.assert_array_equal(fast.cv_results_["mean_test_likelihood"],
                                  default.cv_results_["mean_test_score"])
    np.testing.assert_array_equal(fast.cv_results_["mean_test_likelihood"],
                                  -fast.cv_results_["mean_test_minus"])


def test_a_callable_refit_chooses_as_in_grid_search():
    horse = load_tosca_horse()
    X = poses_to_samples(horse.vertices[:4])
    groups = pose_groups(4)
    laplacian = cotangent_laplacian((horse.vertices[0], horse.faces))
    mus, ns = (1e-3, 1e-2, 1.0), (20,)
    scoring = {"likelihood": log_likelihood_score, "reconstruction": generalization_score}
    fast = RegularizedPCACV(ns, mus, laplacian=laplacian, center=False, cv=GroupKFold(4),
                            scoring=scoring, refit=mu_between_scores,
                            random_state=0).fit(X, groups=groups)
    slow = GridSearchCV(RegularizedPCA(laplacian=laplacian, center=False, random_state=0),
                        {"mu": list(mus), "n_components": list(ns)}, cv=GroupKFold(4),
                        scoring=scoring, refit=mu_between_scores).fit(X, groups=groups)
    assert fast.best_index_ == slow.best_index_ == mu_between_scores(slow.cv_results_)
    # Here the likelihood alone would choose another candidate: the callable chose.
    assert fast.best_index_ != np.argmin(fast.cv_results_["rank_test_likelihood"])
    assert fast.best_params_ == slow.best_params_
    assert not hasattr(fast, "best_score_") and not hasattr(slow, "best_score_")
    overlap = fast.components_ @ (laplacian.mass[:, None] * slow.best_estimator_.components_.T)
    np.testing.assert_allclose(np.abs(np.diag(overlap)), 1.0, atol=1e-6)


@pytest.mark.parametrize("choice, error, match", [
    (lambda results: "first", TypeError, "must return the index of a candidate"),
    (lambda results: True, TypeError, "must return the index of a candidate"),
    (lambda results: 4, IndexError, "0 to 3"),
    (lambda results: -1, IndexError, "0 to 3"),
])
def test_a_refit_callable_that_returns_no_candidate_is_refused(choice, error, match):
    X = np.random.default_rng(6).normal(size=(9, 30))
    with pytest.raises(error, match=match):
        RegularizedPCACV((2, 3), (0.1, 1.0), cv=3, refit=choice).fit(X)


def test_a_fit_keeps_nothing_of_an_earlier_fit():
    X = np.random.default_rng(7).normal(size=(9, 30))
    search = RegularizedPCACV((2, 3), (0.1, 1.0), cv=3).fit(X)
    assert hasattr(search, "best_estimator_") and hasattr(search, "best_score_")
    search.set_params(refit=lambda results: 0).fit(X)
    assert not hasattr(search, "best_score_") and search.best_index_ == 0
    search.set_params(refit=False).fit(X)
    assert not hasattr(search, "best_estimator_")
    with pytest.raises(NotFittedError):
        search.transform(X)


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
    # With a scoring, the score is the scorer's, as GridSearchCV's is (the one refit
    # names, of named scores).
    for scoring, refit in [(generalization_score, True),
                           ({"gen": generalization_score, "ll": log_likelihood_score}, "gen")]:
        search = RegularizedPCACV((2, 4), (0.0, 0.5), cv=2, scoring=scoring,
                                  refit=refit).fit(X)
        grid = GridSearchCV(RegularizedPCA(), {"n_components": [2, 4], "mu": [0.0, 0.5]},
                            cv=2, scoring=scoring, refit=refit).fit(X)
        assert search.best_params_ == grid.best_params_
        assert search.score(X) == pytest.approx(grid.score(X), rel=1e-8)
        assert search.score(X) == pytest.approx(
            generalization_score(search.best_estimator_, X), rel=1e-12)
        # Scored as fitted, whatever set_params changes since.
        before = search.score(X)
        assert search.set_params(scoring=None, refit=True).score(X) == before
    # A callable's one score under the name "score" is a named score, chosen by name.
    search = RegularizedPCACV((2, 4), (0.0, 0.5), cv=2, refit="score",
                              scoring=lambda est, X: {"score": generalization_score(est, X)})
    search.fit(X)
    assert search.score(X) == generalization_score(search.best_estimator_, X)


@pytest.mark.parametrize("solver", ["dense", "krylov"])
def test_reconstruction_errors_of_exactly_represented_rows_are_those_of_gridsearchcv(solver):
    # Rows in the span of three smooth functions, reconstructed to rounding by four
    # components: ||y||^2 - ||z||^2 has no digit left (it gave an error of 1e-8
    # against 1e-16), and the residual is formed.
    n = 300 if solver == "dense" else 1500
    t = np.linspace(0, 1, n)
    smooth = np.array([np.ones(n), np.cos(np.pi * t), np.cos(2 * np.pi * t)])
    X = np.random.default_rng(12).normal(size=(12, 3)) @ smooth
    laplacian = path_laplacian(n)
    fast = RegularizedPCACV((4, 6), (0.0, 0.01), laplacian=laplacian, cv=KFold(3),
                            scoring=generalization_score, solver=solver,
                            random_state=0).fit(X)
    slow = grid_search(laplacian, (0.0, 0.01), (4, 6), KFold(3), X,
                       scoring=generalization_score)
    np.testing.assert_allclose(fast.cv_results_["mean_test_score"],
                               slow.cv_results_["mean_test_score"], rtol=1e-6, atol=1e-14)


@pytest.mark.parametrize("params, error, match", [
    (dict(n_components=()), ValueError, "n_components must be a non-empty sequence of int"),
    (dict(n_components=(2.5,)), TypeError, "n_components must be a non-empty sequence of int"),
    (dict(n_components=(0, 2)), ValueError, "between 1 and n_features=30"),
    (dict(n_components=(31,)), ValueError, "between 1 and n_features=30"),
    (dict(mus=()), ValueError, "mus must be a non-empty sequence"),
    (dict(mus=(-1.0,)), ValueError, "mus must be a non-empty sequence"),
    (dict(mus=(np.nan,)), ValueError, "mus must be a non-empty sequence"),
    (dict(n_components=(True, 2)), TypeError, "n_components must be a number or a 1-D"),
    (dict(n_components=[[1, 2]]), TypeError, "n_components must be a number or a 1-D"),
    (dict(mus=(True,)), TypeError, "mus must be a number or a 1-D"),
])
def test_bad_grids_are_refused(params, error, match):
    X = np.random.default_rng(6).normal(size=(9, 30))
    with pytest.raises(error, match=match):
        RegularizedPCACV(**{"n_components": (2,), "mus": (0.1,), **params}).fit(X)


def test_messages_for_a_list_of_scorers_and_for_missing_entries():
    X = np.random.default_rng(6).normal(size=(9, 30))
    with pytest.raises(ValueError, match="a list of callables has no names .* pass a dict"):
        RegularizedPCACV((2,), (0.1,), scoring=[generalization_score]).fit(X)
    X[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"X contains NaN: fit needs every entry.*complete\(X\)"):
        RegularizedPCACV((2,), (0.1,)).fit(X)


def test_a_complete_basis_asked_of_krylov_names_krylov():
    X = np.random.default_rng(6).normal(size=(6, 4))
    with pytest.raises(ValueError, match="solver='krylov' computes fewer functions than"):
        RegularizedPCACV((3, 4), (0.1,), laplacian=path_laplacian(4), solver="krylov",
                         cv=2).fit(X)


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
    for options in ({"covariance": "truncated", "return_std": True},
                    {"noise_variance": 0.1, "return_std": True}):
        for got, expected in zip(search.complete(partial, **options),
                                 search.best_estimator_.complete(partial, **options)):
            np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(
        search.sample_completions(partial, 3, noise_variance=0.1, random_state=0),
        search.best_estimator_.sample_completions(partial, 3, noise_variance=0.1,
                                                  random_state=0))


# --- grids of one, scorers, folds that cannot be scored, and poses split between folds -----


def test_a_scalar_is_a_grid_of_one():
    X = np.random.default_rng(10).normal(size=(9, 30))
    fast = RegularizedPCACV(3, 0.1, cv=3, random_state=0).fit(X)
    assert fast.cv_results_["params"] == [{"mu": 0.1, "n_components": 3}]
    assert_same_search(fast, grid_search(None, (0.1,), (3,), 3, X))
    np.testing.assert_array_equal(
        fast.transform(X), RegularizedPCACV((3,), (0.1,), cv=3, random_state=0).fit(X)
        .transform(X))
    # GridSearchCV takes lists only; RegularizedPCACV, like RidgeCV's alphas, takes both.
    with pytest.raises(TypeError, match="Single values need to be wrapped in a list"):
        GridSearchCV(RegularizedPCA(), {"mu": 0.1, "n_components": [3]}).fit(X)


@pytest.mark.parametrize("params, match", [
    (dict(n_components=0), "'n_components' parameter of RegularizedPCACV must be an "
                           r"array-like or an int in the range \[1, inf\)"),
    (dict(n_components=2.0), "'n_components' parameter of RegularizedPCACV"),
    (dict(mus=-1.0), r"'mus' parameter of RegularizedPCACV must be an array-like or a "
                     r"float in the range \[0.0, inf\)"),
    (dict(mus=np.inf), "'mus' parameter of RegularizedPCACV"),
    (dict(mus=("a",)), "mus must be a non-empty sequence"),
])
def test_bad_scalars_are_refused(params, match):
    X = np.random.default_rng(6).normal(size=(9, 30))
    with pytest.raises(ValueError, match=match):
        RegularizedPCACV(**{"n_components": 2, "mus": 0.1, **params}).fit(X)


def test_a_mu_whose_prior_weight_overflows_is_refused():
    X = 100 * np.random.default_rng(6).normal(size=(9, 30))
    assert RegularizedPCA(2, mu=1.0).fit(X).prior_scale_ > 2
    with pytest.raises(ValueError, match="mu=.* is too large for the scale of X"):
        RegularizedPCACV((2,), (0.1, np.finfo(float).max / 2), cv=3).fit(X)


@pytest.mark.filterwarnings("ignore:One or more of the test scores are non-finite")
@pytest.mark.parametrize("scoring", [
    "neg_mean_squared_error", ["explained_variance"], {"gen": generalization_score,
                                                       "r2": "r2"}])
def test_scorers_of_predictions_are_refused(scoring):
    X = np.random.default_rng(11).normal(size=(9, 30))
    with pytest.raises(ValueError, match=r"targets y.*generalization_score.*"
                                         r"callable\(estimator, X, y=None\)"):
        RegularizedPCACV((2,), (0.1,), cv=3, scoring=scoring, refit=False).fit(X)
    if isinstance(scoring, str):  # GridSearchCV calls it and every score fails (no y)
        with pytest.warns(UserWarning, match="Scoring failed"):
            slow = GridSearchCV(RegularizedPCA(), {"mu": [0.1], "n_components": [2]}, cv=3,
                                scoring=scoring, refit=False).fit(X)
        assert np.isnan(slow.cv_results_["mean_test_score"]).all()


def test_an_empty_training_fold_is_refused():
    X = np.random.default_rng(12).normal(size=(9, 30))
    rows = np.arange(9)
    only = [(rows[:0], rows)]
    with pytest.raises(ValueError, match="All the 2 fits failed"):
        grid_search(None, (0.1, 1.0), (2,), only, X)
    with pytest.raises(ValueError, match="fold 0 of cv has no training rows"):
        RegularizedPCACV((2,), (0.1, 1.0), cv=only).fit(X)
    # Among other folds GridSearchCV makes every mean score NaN; nothing to choose from.
    among = [(rows[3:], rows[:3]), (np.zeros(9, bool), np.ones(9, bool))]
    with pytest.raises(ValueError, match="fold 1 of cv has no training rows"):
        RegularizedPCACV((2,), (0.1, 1.0), cv=among).fit(X)


class _Unpaired:
    """A splitter whose folds are the training rows alone."""

    def split(self, X, y=None, groups=None):
        yield (np.arange(4),)

    def get_n_splits(self, X=None, y=None, groups=None):
        return 1


def test_folds_of_other_than_row_indices_are_named():
    X = np.random.default_rng(12).normal(size=(6, 30))
    rows = np.arange(6)
    for cv, match in [
            ([(rows[:4], np.array([10]))], r"test rows of fold 0 of cv must be indices "
                                           r"of the 6 rows of X, got \[10\]"),
            ([(rows[:4] * 1.0, rows[4:])], "training rows of fold 0 of cv must be a 1-D "
                                           "array of row indices"),
            ([(rows[:4, None], rows[4:])], r"got shape \(4, 1\)"),
            (_Unpaired(), "fold 0 of cv is not a \\(train, test\\) pair")]:
        with pytest.raises(ValueError, match=match):
            RegularizedPCACV((2,), (0.1,), cv=cv).fit(X)
    # Negative indices and boolean masks are rows, as in GridSearchCV.
    masks = [(rows < 4, rows >= 4)]
    negative = [(rows[:4] - 6, rows[4:])]
    first = RegularizedPCACV((2,), (0.1,), cv=[(rows[:4], rows[4:])]).fit(X)
    for cv in (masks, negative):
        search = RegularizedPCACV((2,), (0.1,), cv=cv).fit(X)
        assert search.cv_results_["mean_test_score"] == first.cv_results_["mean_test_score"]


@pytest.mark.filterwarnings("ignore:One or more of the test scores are non-finite")
def test_an_empty_test_fold_warns_as_in_grid_search():
    X = np.random.default_rng(13).normal(size=(9, 30))
    rows = np.arange(9)
    cv = [(rows[3:], rows[:3]), (rows, rows[:0]), (rows[:6], rows[6:])]
    with pytest.warns(UserWarning, match="fold 1 of cv has no test rows: the scores there "
                                         "are NaN"):
        fast = RegularizedPCACV((2, 3), (0.1, 1.0), cv=cv).fit(X)
    with pytest.warns(UserWarning, match="Scoring failed"):
        slow = grid_search(None, (0.1, 1.0), (2, 3), cv, X)
    assert np.isnan(fast.cv_results_["split1_test_score"]).all()
    for k in (0, 2):
        np.testing.assert_allclose(fast.cv_results_[f"split{k}_test_score"],
                                   slow.cv_results_[f"split{k}_test_score"], rtol=1e-6)
    np.testing.assert_array_equal(fast.cv_results_["rank_test_score"],
                                  slow.cv_results_["rank_test_score"])
    assert np.isnan(fast.best_score_) and np.isnan(slow.best_score_)
    assert fast.best_params_ == slow.best_params_
    with pytest.raises(ValueError, match="no fold of cv has test rows"):
        RegularizedPCACV((2,), (0.1,), cv=[(rows, rows[:0])]).fit(X)
    with pytest.raises(ValueError, match="cv gives no folds"):
        RegularizedPCACV((2,), (0.1,), cv=[]).fit(X)


@pytest.mark.filterwarnings("ignore:One or more of the test scores are non-finite")
def test_nan_scores_rank_last_as_in_grid_search():
    X = np.random.default_rng(14).normal(size=(12, 30))

    def scorer(estimator, X):  # NaN for one candidate
        return np.nan if estimator.n_components == 3 else estimator.score(X)

    fast = RegularizedPCACV((2, 3, 4), (0.1, 1.0), cv=3, scoring=scorer).fit(X)
    slow = grid_search(None, (0.1, 1.0), (2, 3, 4), 3, X, scoring=scorer)
    assert np.isnan(fast.cv_results_["mean_test_score"]).sum() == 2
    np.testing.assert_array_equal(fast.cv_results_["rank_test_score"],
                                  slow.cv_results_["rank_test_score"])
    assert fast.best_params_ == slow.best_params_


def test_without_refit_the_error_says_so():
    from sklearn.exceptions import NotFittedError

    X = np.random.default_rng(15).normal(size=(9, 30))
    search = RegularizedPCACV((2, 3), (0.1,), cv=3, refit=False).fit(X)
    slow = GridSearchCV(RegularizedPCA(), {"mu": [0.1], "n_components": [2, 3]}, cv=3,
                        refit=False).fit(X)
    with pytest.raises(AttributeError):  # GridSearchCV's error
        slow.transform(X)
    for method in [search.transform, search.score, search.complete, search.score_samples]:
        with pytest.raises(NotFittedError, match="fitted with refit=False, which keeps no "
                                                  "model"):
            method(X)
    with pytest.raises(NotFittedError, match="fitted with refit=False, which keeps no model"):
        search.get_feature_names_out()
    with pytest.raises(AttributeError, match="refit=False, which keeps no model"):
        search.components_
    assert not hasattr(search, "noise_variance_")
    with pytest.raises(NotFittedError, match="is not fitted yet"):  # before any fit
        RegularizedPCACV().transform(X)


def test_one_row_training_folds_score_a_point_mass_nan_as_grid_search_cv():
    # One centred row has no variance: at mu = 0 the model is a point mass, whose
    # score raises (GridSearchCV then scores NaN); mu > 0 has the prior's density.
    X = np.random.default_rng(16).normal(size=(4, 30))
    cv = [(np.array([k]), np.delete(np.arange(4), k)) for k in range(4)]
    with pytest.warns(UserWarning, match="has no likelihood"):
        fast = RegularizedPCACV((2,), (0.0, 0.1), cv=cv).fit(X)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        slow = grid_search(None, (0.0, 0.1), (2,), cv, X)
    for key in ("mean_test_score", "rank_test_score"):
        np.testing.assert_allclose(fast.cv_results_[key], slow.cv_results_[key], rtol=1e-6)
    assert np.isnan(fast.cv_results_["mean_test_score"][0])
    assert np.isfinite(fast.cv_results_["mean_test_score"][1])
    assert fast.best_params_ == {"mu": 0.1, "n_components": 2}


def bent_sheets(n_poses, nx=13, ny=7, seed=0):
    """A flat grid mesh and isometric poses of it: rolled around cylinders, moved rigidly."""
    x, y = np.meshgrid(np.linspace(0, 2, nx), np.linspace(0, 1, ny))
    x, y = x.ravel(), y.ravel()
    index = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = (index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, :-1].ravel(),
                  index[1:, 1:].ravel())
    F = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    rng = np.random.default_rng(seed)
    poses = [np.column_stack([x, y, np.zeros_like(x)])]
    for radius in rng.uniform(0.8, 3.0, size=n_poses - 1):
        V = np.column_stack([radius * np.sin(x / radius), y, radius * (1 - np.cos(x / radius))])
        rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        poses.append(V @ rotation + rng.normal(size=3))
    return np.array(poses), F


def fit_stops_at_a_warning(search, X, match, **fit_params):
    """Fit, stopped by the first warning, which must match."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        with pytest.raises(UserWarning, match=match):
            search.fit(X, **fit_params)


def test_split_poses_warn():
    poses, F = bent_sheets(8)
    laplacian = cotangent_laplacian((poses[0], F))
    X = poses_to_samples(poses)
    search = RegularizedPCACV((2,), (1.0,), laplacian=laplacian, center=False)
    with pytest.warns(UserWarning, match=r"look like the x, y, z coordinates of 8 poses.*"
                                         r"groups=pose_groups\(8\)"):
        search.fit(X)  # 5 folds of 24 rows split poses
    # Groups of rows, not of poses.
    fit_stops_at_a_warning(clone(search).set_params(cv=GroupKFold(4)), X,
                           "coordinates of 8 poses", groups=np.arange(24) // 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Folds that keep every pose whole, with groups or by the fold sizes.
        clone(search).set_params(cv=GroupKFold(4)).fit(X, groups=pose_groups(8))
        clone(search).set_params(cv=KFold(4)).fit(X)
        # No laplacian of the surface: the chain over the vertices.
        clone(search).set_params(laplacian=None).fit(X)


def test_functions_that_are_not_poses_do_not_warn():
    poses, F = bent_sheets(2)
    laplacian = cotangent_laplacian((poses[0], F))
    V = poses[0]
    rng = np.random.default_rng(17)
    sources = V[rng.choice(len(V), 12, replace=False)]
    distances = np.linalg.norm(V[None] - sources[:, None], axis=2)  # energy 3 x the area
    near = sources[:1] + 0.02 * rng.normal(size=(12, 3))
    close = np.linalg.norm(V[None] - near[:, None], axis=2) * np.sqrt(2 / 3)  # energy 2 x
    smooth = np.array([np.cos(k * V[:, 0] + rng.uniform(0, 6)) * np.cos(m * V[:, 1])
                       for k, m in rng.integers(1, 4, size=(12, 2))])
    smooth *= np.sqrt(2 * laplacian.mass.sum() / 3 / np.einsum(
        "ij,ij->i", smooth, (laplacian.stiffness @ smooth.T).T))[:, None]
    for X in [distances, close, smooth]:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            RegularizedPCACV((2,), (1.0,), laplacian=laplacian, center=False).fit(X)


def test_the_horse_poses_split_between_folds_warn():
    horse = load_tosca_horse()
    X = poses_to_samples(horse.vertices)
    laplacian = cotangent_laplacian((horse.vertices[0], horse.faces))
    fit_stops_at_a_warning(RegularizedPCACV((2,), (1.0,), laplacian=laplacian), X,
                           "coordinates of 8 poses")
