"""RegularizedPCA against independent dense computations."""

import pickle
from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from conftest import igl_laplacian
from sklearn.base import clone
from sklearn.decomposition import PCA

from skrpca import _solvers
from skrpca import (
    Laplacian,
    RegularizedPCA,
    cotangent_laplacian,
    generalization_score,
    path_laplacian,
)
from skrpca.datasets import make_icosphere


# --- an independent reference, in the generalized (p) frame -------------------------
def reference(laplacian, X, mu, n_components, *, center, keep_constants):
    """Solve ``A (C + mu s W^+) A p = sigma A p`` with generalized dense eigh.

    Built from the definitions in the README, not from the package: ``W^+`` by
    ``np.linalg.pinv`` in the A inner product, the constants' complement by
    ``scipy.linalg.null_space``, the generalized problem by ``eigh(a, b)``.
    """
    W = laplacian.stiffness.toarray()
    mass = laplacian.mass
    A = np.diag(mass)
    Xc = X - X.mean(axis=0) if center else X
    C = Xc.T @ Xc / max(len(X) - 1, 1)
    inv_sqrt = np.diag(1 / np.sqrt(mass))
    W_pinv = inv_sqrt @ np.linalg.pinv(inv_sqrt @ W @ inv_sqrt, rcond=1e-10, hermitian=True) @ inv_sqrt
    lbo = scipy.linalg.eigh(W, A, eigvals_only=True)
    n_null = laplacian.n_connected_components
    lambda_1 = lbo[n_null]
    sigma_1 = np.linalg.eigvalsh(np.sqrt(A) @ C @ np.sqrt(A))[-1]
    s = sigma_1 * lambda_1
    K = A @ (C + mu * s * W_pinv) @ A
    if keep_constants:
        labels = laplacian.component_labels
        indicators = np.stack([(labels == c).astype(float) for c in range(n_null)], axis=1)
        B = scipy.linalg.null_space(indicators.T @ A)  # A-orthogonal to the constants
        sigma, Y = scipy.linalg.eigh(B.T @ K @ B, B.T @ A @ B)
        P = B @ Y[:, ::-1][:, : n_components - n_null]
        sigma = sigma[::-1][: n_components - n_null]
    else:
        sigma, P = scipy.linalg.eigh(K, A)
        sigma, P = sigma[::-1][:n_components], P[:, ::-1][:, :n_components]
    return sigma, P, s, K


def assert_is_reference(model, laplacian, sigma, P_ref, s, n_const):
    """The model's prior scale, A-orthonormal components, and variances and span past
    the ``n_const`` kept constants, against :func:`reference`'s."""
    mass = laplacian.mass
    P = model.components_.T
    assert model.prior_scale_ == pytest.approx(s, rel=1e-10)
    np.testing.assert_allclose(P.T @ (mass[:, None] * P), np.eye(P.shape[1]), atol=1e-10)
    np.testing.assert_allclose(model.explained_variance_[n_const:], sigma, rtol=1e-8)
    # Each component is an eigenvector: the A-projection of P_ref's span matches.
    overlap = P_ref.T @ (mass[:, None] * P[:, n_const:])
    assert np.linalg.svd(overlap, compute_uv=False).min() > 1 - 1e-7


@pytest.fixture(scope="module")
def mesh_problem(small_mesh):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    rng = np.random.default_rng(0)
    # Six "poses": smooth deformations of the coordinate functions.
    X = np.vstack([(V * (1 + 0.1 * rng.normal(size=3))).T + 0.05 * np.sin(3 * V[:, [1]]).T
                   for _ in range(2)])
    return laplacian, X


@pytest.mark.parametrize("center", [True, False])
@pytest.mark.parametrize("keep_constants", [True, False])
@pytest.mark.parametrize("mu", [0.01, 1.0, 100.0])
@pytest.mark.parametrize("solver", ["dense", "lanczos", "arpack"])
def test_matches_dense_reference(mesh_problem, center, keep_constants, mu, solver):
    laplacian, X = mesh_problem
    n_components = 20
    model = RegularizedPCA(n_components, mu=mu, laplacian=laplacian, center=center,
                           keep_constants=keep_constants, solver=solver, random_state=0).fit(X)
    assert model.solver_ == solver
    sigma, P_ref, s, K = reference(laplacian, X, mu, n_components, center=center,
                                   keep_constants=keep_constants)
    mass = laplacian.mass
    P = model.components_.T
    n_const = laplacian.n_connected_components if keep_constants else 0
    assert_is_reference(model, laplacian, sigma, P_ref, s, n_const)
    # The objective on the non-constant part equals the optimum.
    objective = np.trace(P[:, n_const:].T @ K @ P[:, n_const:])
    assert objective == pytest.approx(sigma.sum(), rel=1e-9)
    if keep_constants:
        ones = np.ones(len(mass))
        coefficients = P.T @ (mass * ones)
        np.testing.assert_allclose(P @ coefficients, ones, atol=1e-10)
        # The constants' explained variance is the sample variance along them.
        Xc = X - X.mean(axis=0) if center else X
        C = Xc.T @ Xc / (len(X) - 1)
        q = P[:, 0]
        assert model.explained_variance_[0] == pytest.approx(
            (mass * q) @ C @ (mass * q), rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("mu", [0.0, 0.01, 1.0])
@pytest.mark.parametrize("solver", ["dense", "lanczos"])
def test_more_rows_than_vertices_matches_dense_reference(mesh_problem, mu, solver):
    # Past n_features rows the fit works on a factor of G G^T from its eigendecomposition:
    # the same model as the dense definition, and at mu = 0 the A-weighted PCA.
    laplacian, X = mesh_problem
    n_vertices = laplacian.n_vertices
    rng = np.random.default_rng(7)
    X_tall = rng.normal(size=(n_vertices + 40, len(X))) @ X
    X_tall += 1e-3 * rng.normal(size=X_tall.shape)
    n_components = 20
    model = RegularizedPCA(n_components, mu=mu, laplacian=laplacian, keep_constants=False,
                           solver=solver, random_state=0).fit(X_tall)
    sigma, P_ref, s, _ = reference(laplacian, X_tall, mu, n_components, center=True,
                                   keep_constants=False)
    assert_is_reference(model, laplacian, sigma, P_ref, s, 0)
    mass = laplacian.mass
    if mu == 0:
        weighted = PCA(n_components).fit(X_tall * np.sqrt(mass))
        np.testing.assert_allclose(model.explained_variance_, weighted.explained_variance_,
                                   rtol=1e-8)


def test_several_components_keep_one_constant_each(two_spheres):
    V, F = two_spheres
    laplacian = igl_laplacian(V, F)
    assert laplacian.n_connected_components == 2
    rng = np.random.default_rng(1)
    X = np.vstack([V.T * (1 + 0.1 * rng.normal()) for _ in range(2)])
    for solver in ["dense", "arpack"]:
        model = RegularizedPCA(15, mu=1.0, laplacian=laplacian, center=False,
                               solver=solver, random_state=0).fit(X)
        labels = laplacian.component_labels
        for c in range(2):
            indicator = (labels == c).astype(float)
            P = model.components_.T
            projection = P @ (P.T @ (laplacian.mass * indicator))
            np.testing.assert_allclose(projection, indicator, atol=1e-10)
        sigma, *_ = reference(laplacian, X, 1.0, 15, center=False, keep_constants=True)
        np.testing.assert_allclose(model.explained_variance_[2:], sigma, rtol=1e-8)


def test_mu_zero_equals_sklearn_pca():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(12, 40)) @ rng.normal(size=(40, 40))
    # At mu = 0 the data part is a thin SVD whatever the solver.
    ours = RegularizedPCA(8, mu=0.0).fit(X)
    assert ours.solver_ == "svd"
    theirs = PCA(8).fit(X)
    np.testing.assert_allclose(ours.explained_variance_, theirs.explained_variance_, rtol=1e-10)
    np.testing.assert_allclose(ours.explained_variance_ratio_,
                               theirs.explained_variance_ratio_, rtol=1e-10)
    signs = np.sign(np.sum(ours.components_ * theirs.components_, axis=1))
    np.testing.assert_allclose(ours.components_ * signs[:, None], theirs.components_, atol=1e-10)
    np.testing.assert_allclose(np.abs(ours.transform(X)), np.abs(theirs.transform(X)), atol=1e-8)


def test_mu_zero_past_the_data_rank_is_the_prior_on_the_complement(mesh_problem):
    laplacian, X = mesh_problem
    n_components = 15  # 6 samples, rank 5 after centering
    model = RegularizedPCA(n_components, mu=0.0, laplacian=laplacian,
                           keep_constants=False).fit(X)
    mass = laplacian.mass
    P = model.components_.T
    np.testing.assert_allclose(P.T @ (mass[:, None] * P), np.eye(n_components), atol=1e-10)
    rank = np.linalg.matrix_rank(X - X.mean(0))
    # Inside the data span, the A-weighted PCA: sklearn's of the rows times sqrt(mass).
    weighted = PCA(rank).fit(X * np.sqrt(mass)).explained_variance_
    np.testing.assert_allclose(model.explained_variance_[:rank], weighted, rtol=1e-8)
    np.testing.assert_allclose(model.explained_variance_[rank:], 0.0)
    # The completion: leading eigenvectors of W^+ restricted to the A-complement of
    # the data span (and of nothing else, since keep_constants=False).
    W = laplacian.stiffness.toarray()
    inv_sqrt = np.diag(1 / np.sqrt(mass))
    W_pinv = inv_sqrt @ np.linalg.pinv(inv_sqrt @ W @ inv_sqrt, rcond=1e-10, hermitian=True) @ inv_sqrt
    A = np.diag(mass)
    B = scipy.linalg.null_space(P[:, :rank].T @ A)
    values = scipy.linalg.eigh(B.T @ A @ W_pinv @ A @ B, B.T @ A @ B, eigvals_only=True)[::-1]
    rest = P[:, rank:]
    np.testing.assert_allclose(np.diag(rest.T @ A @ W_pinv @ A @ rest),
                               values[: n_components - rank], rtol=1e-8)


def test_large_mu_gives_the_laplace_beltrami_eigenbasis(mesh_problem):
    laplacian, X = mesh_problem
    W = laplacian.stiffness.toarray()
    A = np.diag(laplacian.mass)
    _, Phi = scipy.linalg.eigh(W, A)
    for m in [10, 25]:
        model = RegularizedPCA(m, mu=1e9, laplacian=laplacian, random_state=0).fit(X)
        overlap = Phi[:, :m].T @ A @ model.components_.T
        cosines = np.linalg.svd(overlap, compute_uv=False)
        assert cosines.min() > 1 - 1e-6
    # Without the constants, large mu loses them: the basis is A-orthogonal to 1.
    model = RegularizedPCA(10, mu=1e9, laplacian=laplacian, keep_constants=False).fit(X)
    ones = np.ones(laplacian.n_vertices)
    assert np.abs(model.components_ @ (laplacian.mass * ones)).max() < 1e-6


def test_a_mu_whose_prior_weight_overflows_is_refused(mesh_problem):
    # mu * prior_scale_ past the float64 range made the variances infinite, and the
    # standard deviations and draws of complete() NaN.
    laplacian, X = mesh_problem
    scale = RegularizedPCA(3, mu=1.0, laplacian=laplacian).fit(100 * X).prior_scale_
    mu = np.finfo(float).max / 2
    assert scale > 2  # mu * scale overflows
    with pytest.raises(ValueError, match="mu=.* is too large for the scale of X"):
        RegularizedPCA(3, mu=mu, laplacian=laplacian).fit(100 * X)
    # Below it, the fit is the Laplacian's eigenbasis, with finite variances: those of
    # the prior alone, mu * prior_scale_ / lambda_k (the constant first, of variance 0).
    model = RegularizedPCA(3, mu=1e-3 * mu / scale, laplacian=laplacian).fit(100 * X)
    assert np.all(np.isfinite(model.explained_variance_))
    values, Phi = scipy.linalg.eigh(laplacian.stiffness.toarray(), np.diag(laplacian.mass))
    overlap = Phi[:, :3].T @ (laplacian.mass[:, None] * model.components_.T)
    assert np.linalg.svd(overlap, compute_uv=False).min() > 1 - 1e-6
    prior = model.mu * model.prior_scale_ / values[1:3]
    np.testing.assert_allclose(model.explained_variance_[1:], prior, rtol=1e-6)


def test_transform_and_inverse_follow_the_formulas(mesh_problem):
    laplacian, X = mesh_problem
    model = RegularizedPCA(12, mu=0.3, laplacian=laplacian).fit(X)
    mass = laplacian.mass
    Y = X + 0.01 * np.random.default_rng(3).normal(size=X.shape)
    Z = model.transform(Y)
    np.testing.assert_allclose(Z, (Y - model.mean_) @ (mass[:, None] * model.components_.T))
    np.testing.assert_allclose(model.inverse_transform(Z), Z @ model.components_ + model.mean_)
    np.testing.assert_allclose(model.fit_transform(X), model.transform(X), atol=1e-12)
    # The projection is idempotent; generalization_score is minus its A-weighted error.
    R = model.inverse_transform(model.transform(Y))
    np.testing.assert_allclose(model.inverse_transform(model.transform(R)), R, atol=1e-10)
    errors = ((Y - R) ** 2) @ mass
    assert generalization_score(model, Y) == pytest.approx(
        -np.mean(np.sqrt(errors / mass.sum())))


def test_whiten_scales_coordinates_to_unit_variance():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(50, 20)) * np.linspace(1, 5, 20)
    model = RegularizedPCA(5, mu=0.0, whiten=True).fit(X)
    Z = model.transform(X)
    np.testing.assert_allclose(Z.var(axis=0, ddof=1), 1.0, rtol=1e-10)
    plain = RegularizedPCA(5, mu=0.0).fit(X)
    np.testing.assert_allclose(model.inverse_transform(Z), plain.inverse_transform(plain.transform(X)))


def test_whiten_leaves_a_level_the_rows_share_unscaled():
    # Rows of one A-weighted level have no variance along the constants: 0, not the
    # rounding of the product that finds it, so whitening leaves that coordinate as
    # it is (a shift by 1 moves it by sqrt(area), the constant being 1 / sqrt(area)).
    V, F = make_icosphere(2, bumps=0.1, random_state=0)
    laplacian = cotangent_laplacian((V, F))
    mass = laplacian.mass
    X = np.random.default_rng(0).normal(size=(6, len(V)))
    X -= ((X @ mass) / mass.sum())[:, None]
    for center in (True, False):
        model = RegularizedPCA(3, mu=0.01, laplacian=laplacian, center=center,
                               whiten=True, solver="dense").fit(X)
        assert model.explained_variance_[0] == 0.0
        shift = model.transform(X + 1.0)[:, 0] - model.transform(X)[:, 0]
        np.testing.assert_allclose(np.abs(shift), np.sqrt(mass.sum()), rtol=1e-10)


def test_a_large_offset_in_one_column_keeps_the_variance_of_the_others():
    # The rounding of a column's mean is bounded by that column's entries: 1e14 added
    # to one column leaves the variance of all of them, which plain X has.
    V, F = make_icosphere(2, bumps=0.1, random_state=0)
    laplacian = cotangent_laplacian((V, F))
    X = np.random.default_rng(0).normal(size=(6, len(V)))
    shifted = X.copy()
    shifted[:, 0] += 1e14
    for mu in (0.0, 0.01):
        plain = RegularizedPCA(3, mu=mu, laplacian=laplacian, solver="dense").fit(X)
        model = RegularizedPCA(3, mu=mu, laplacian=laplacian, solver="dense").fit(shifted)
        np.testing.assert_allclose(model.explained_variance_, plain.explained_variance_,
                                   rtol=1e-2)
        assert model.prior_scale_ == pytest.approx(plain.prior_scale_, rel=1e-2)


def test_float_n_components_is_a_variance_fraction():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(30, 25)) * np.linspace(5, 0.1, 25)
    for fraction in [0.5, 0.8, 0.95]:
        ours = RegularizedPCA(fraction, mu=0.0).fit(X)
        assert ours.n_components_ == PCA(fraction).fit(X).n_components_
        hybrid = RegularizedPCA(fraction, mu=1.0).fit(X)
        assert hybrid.explained_variance_ratio_.sum() >= fraction
        assert hybrid.explained_variance_ratio_[:-1].sum() < fraction


def test_float32_output_and_float64_solve():
    rng = np.random.default_rng(6)
    X = rng.normal(size=(10, 30))
    model32 = RegularizedPCA(6, mu=0.5).fit(X.astype(np.float32))
    model64 = RegularizedPCA(6, mu=0.5).fit(X)
    assert model32.transform(X.astype(np.float32)).dtype == np.float32
    assert model32.components_.dtype == np.float64
    np.testing.assert_allclose(model32.explained_variance_, model64.explained_variance_, rtol=1e-5)


def test_pickle_round_trip_and_determinism(mesh_problem):
    laplacian, X = mesh_problem
    laplacian = pickle.loads(pickle.dumps(laplacian))  # a copy with empty caches
    model = RegularizedPCA(20, mu=1.0, laplacian=laplacian, solver="arpack", random_state=7).fit(X)
    again = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(again.transform(X), model.transform(X))
    assert isinstance(again.laplacian, Laplacian)
    # The same random_state on a fresh copy of the operator (no cached solutions).
    fresh = pickle.loads(pickle.dumps(laplacian))
    refit = RegularizedPCA(20, mu=1.0, laplacian=fresh, solver="arpack", random_state=7).fit(X)
    np.testing.assert_array_equal(refit.components_, model.components_)


def test_the_fitted_model_does_not_read_parameters_set_after_the_fit(mesh_problem):
    # The model's Gaussian is that of the fit: set_params(mu=...) without a new fit
    # changes neither its noise variance, its score nor its completions.
    laplacian, X = mesh_problem
    partial = X[:1].copy()
    partial[0, :20] = np.nan
    first = RegularizedPCA(5, mu=0.1, laplacian=laplacian).fit(X)
    second = RegularizedPCA(5, mu=0.1, laplacian=laplacian).fit(X)
    second.set_params(mu=100.0)
    assert second.noise_variance_ == first.noise_variance_
    assert second.score(X) == first.score(X)
    np.testing.assert_array_equal(second.complete(partial), first.complete(partial))
    # And reading a fitted value before set_params changes nothing either.
    third = RegularizedPCA(5, mu=0.1, laplacian=laplacian).fit(X)
    third.complete(partial, covariance="truncated")
    third.set_params(mu=100.0)
    np.testing.assert_array_equal(third.complete(partial, covariance="truncated"),
                                  first.complete(partial, covariance="truncated"))


def test_signs_are_deterministic(mesh_problem):
    laplacian, X = mesh_problem
    model = RegularizedPCA(10, mu=1.0, laplacian=laplacian).fit(X)
    rows = np.arange(10)
    largest = model.components_[rows, np.argmax(np.abs(model.components_), axis=1)]
    assert np.all(largest > 0)


def test_clone_shares_the_laplacian(mesh_problem):
    laplacian, _ = mesh_problem
    model = RegularizedPCA(5, laplacian=laplacian)
    assert clone(model).laplacian is laplacian


def test_default_laplacian_is_the_path():
    X = np.random.default_rng(8).normal(size=(5, 12))
    model = RegularizedPCA(4).fit(X)
    explicit = RegularizedPCA(4, laplacian=path_laplacian(12)).fit(X)
    np.testing.assert_allclose(model.components_, explicit.components_)
    assert model.laplacian_.n_vertices == 12


def test_one_sample_uses_the_prior_alone():
    X = np.random.default_rng(9).normal(size=(1, 16))
    model = RegularizedPCA(4, mu=1.0).fit(X)
    lap = path_laplacian(16)
    # No sample variance: s = lambda_1 and the basis is the LBO eigenbasis (DCT-II).
    assert model.prior_scale_ == pytest.approx(4 * np.sin(np.pi / 32) ** 2)
    _, Phi = scipy.linalg.eigh(lap.stiffness.toarray())
    cosines = np.linalg.svd(Phi[:, :4].T @ model.components_.T, compute_uv=False)
    np.testing.assert_allclose(cosines, 1.0, atol=1e-10)


# --- invalid input -------------------------------------------------------------------
@pytest.mark.parametrize(
    "params, error, match",
    [
        ({"n_components": 0}, ValueError, "n_components"),
        ({"n_components": 1.5}, ValueError, "n_components"),
        ({"n_components": "3"}, ValueError, "n_components"),
        ({"n_components": True}, TypeError, "n_components must be an int, a float"),
        ({"mu": -1.0}, ValueError, "mu"),
        ({"mu": "big"}, ValueError, "mu"),
        ({"mu": np.inf}, ValueError, r"mu.*range \[0.0, inf\)"),
        ({"laplacian": "mesh"}, ValueError, "laplacian"),
        ({"center": "yes"}, ValueError, "center"),
        ({"keep_constants": 2}, ValueError, "keep_constants"),
        ({"whiten": None}, ValueError, "whiten"),
        ({"solver": "lapack"}, ValueError, "solver"),
        ({"tol": -1e-3}, ValueError, "tol"),
        ({"random_state": "seed"}, ValueError, "random_state"),
        ({"n_components": 31}, ValueError, r"n_components=31 must be between 1 and n_features=30"),
        ({"laplacian": path_laplacian(29)}, ValueError, "n_features=30 columns but the laplacian has 29"),
    ],
)
def test_invalid_parameters(params, error, match):
    X = np.random.default_rng(10).normal(size=(5, 30))
    with pytest.raises(error, match=match):
        RegularizedPCA(**params).fit(X)


def test_invalid_data():
    model = RegularizedPCA(2)
    with pytest.raises(ValueError, match="NaN"):
        model.fit(np.full((3, 4), np.nan))
    with pytest.raises(ValueError, match="2D array"):
        model.fit(np.ones(4))
    X = np.random.default_rng(11).normal(size=(5, 6))
    model.fit(X)
    with pytest.raises(ValueError, match="features"):
        model.transform(np.ones((2, 5)))
    with pytest.raises(ValueError, match="n_components_=2"):
        model.inverse_transform(np.ones((2, 3)))


def test_arpack_needs_fewer_components_than_vertices():
    X = np.random.default_rng(12).normal(size=(5, 6))
    laplacian = path_laplacian(6)
    with pytest.raises(ValueError, match="solver='arpack' computes fewer functions than "
                       "n_features=6"):
        RegularizedPCA(6, mu=1.0, solver="arpack", laplacian=laplacian).fit(X)
    assert laplacian._cache == {}  # said before the operator is factored
    # At mu = 0 the complete basis is the data span and the prior's remainder, dense.
    for solver in ("arpack", "lanczos", "krylov"):
        model = RegularizedPCA(6, mu=0.0, solver=solver, laplacian=laplacian).fit(X)
        assert model.n_components_ == 6


# --- scikit-learn integration ----------------------------------------------------------
def pose_data(mesh_problem, n_poses=6, seed=13):
    laplacian, X = mesh_problem
    rng = np.random.default_rng(seed)
    base = X[:3]
    poses = [base * (1 + 0.05 * rng.normal(size=(3, 1))) + 0.02 * rng.normal(size=(3, 1))
             for _ in range(n_poses)]
    return laplacian, np.vstack(poses), np.repeat(np.arange(n_poses), 3)


def test_pipeline_with_preprocessing_and_a_regressor(mesh_problem):
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import FunctionTransformer, StandardScaler

    laplacian, X, groups = pose_data(mesh_problem)
    y = groups.astype(float)
    pipe = make_pipeline(FunctionTransformer(np.negative), StandardScaler(with_std=False),
                         RegularizedPCA(8, mu=0.1, laplacian=laplacian), Ridge(alpha=1e-3))
    pipe.fit(X, y)
    model = pipe[2]
    expected = RegularizedPCA(8, mu=0.1, laplacian=laplacian).fit(-X - (-X).mean(0))
    np.testing.assert_allclose(model.explained_variance_, expected.explained_variance_,
                               rtol=1e-10)
    # The coordinates the regressor is given follow the transform's formula.
    Z = pipe[:3].transform(X)
    mass = laplacian.mass
    np.testing.assert_allclose(
        Z, (-X - (-X).mean(0) - model.mean_) @ (mass[:, None] * model.components_.T),
        atol=1e-12 * np.abs(X).max())


def test_grid_search_over_mu_and_n_components_with_pose_groups(mesh_problem):
    from sklearn.model_selection import GridSearchCV, GroupKFold, cross_val_score

    laplacian, X, groups = pose_data(mesh_problem)
    grid = {"mu": [0.01, 1.0, 100.0], "n_components": [5, 10]}
    search = GridSearchCV(RegularizedPCA(laplacian=laplacian, center=False), grid,
                          cv=GroupKFold(3)).fit(X, groups=groups)
    # Each candidate's score equals a direct cross-validation with the same folds.
    for params, score in zip(search.cv_results_["params"], search.cv_results_["mean_test_score"]):
        fresh = Laplacian(laplacian.stiffness, laplacian.mass)  # no cached solutions
        direct = cross_val_score(RegularizedPCA(laplacian=fresh, center=False, **params), X,
                                 groups=groups, cv=GroupKFold(3))
        assert score == pytest.approx(direct.mean(), rel=1e-8)
    # One candidate's fold scores by hand: the mean Gaussian log-density of each held-out
    # fold under the model fitted on the others.
    best = search.cv_results_["params"][search.best_index_]
    by_hand = []
    for train, test in GroupKFold(3).split(X, groups=groups):
        fold = RegularizedPCA(laplacian=laplacian, center=False, **best).fit(X[train])
        density = scipy.stats.multivariate_normal(fold.mean_, fold.get_covariance())
        by_hand.append(density.logpdf(X[test]).mean())
    assert search.best_score_ == pytest.approx(np.mean(by_hand), rel=1e-8)
    # More components never represent held-out poses worse at the same mu.
    scores = search.cv_results_["mean_test_score"].reshape(3, 2)
    assert np.all(scores[:, 1] >= scores[:, 0] - 1e-12)


def test_grid_search_in_two_processes(mesh_problem):
    from sklearn.model_selection import GridSearchCV, GroupKFold

    laplacian, X, groups = pose_data(mesh_problem)
    grid = {"mu": [0.01, 1.0], "n_components": [6, 12]}
    serial = GridSearchCV(RegularizedPCA(laplacian=laplacian), grid, cv=GroupKFold(3))
    parallel = GridSearchCV(RegularizedPCA(laplacian=laplacian), grid, cv=GroupKFold(3),
                            n_jobs=2)
    serial.fit(X, groups=groups)
    parallel.fit(X, groups=groups)
    np.testing.assert_allclose(parallel.cv_results_["mean_test_score"],
                               serial.cv_results_["mean_test_score"], rtol=1e-8)
    assert parallel.best_params_ == serial.best_params_


@pytest.mark.slow
def test_grid_search_on_a_dask_cluster(mesh_problem):
    distributed = pytest.importorskip("distributed")
    import joblib
    from sklearn.model_selection import GridSearchCV, GroupKFold

    laplacian, X, groups = pose_data(mesh_problem)
    grid = {"mu": [0.01, 1.0], "n_components": [6, 12]}
    serial = GridSearchCV(RegularizedPCA(laplacian=laplacian), grid, cv=GroupKFold(3))
    serial.fit(X, groups=groups)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        with joblib.parallel_backend("dask"):
            on_dask = GridSearchCV(RegularizedPCA(laplacian=laplacian), grid,
                                   cv=GroupKFold(3), n_jobs=-1).fit(X, groups=groups)
        assert len(client.scheduler_info()["workers"]) == 2
    np.testing.assert_allclose(on_dask.cv_results_["mean_test_score"],
                               serial.cv_results_["mean_test_score"], rtol=1e-8)


@pytest.mark.parametrize("library", ["pandas", "polars"])
def test_set_output_names_the_columns(library):
    module = pytest.importorskip(library)
    X = np.random.default_rng(14).normal(size=(6, 20))
    model = RegularizedPCA(4).set_output(transform=library).fit(X)
    Z = model.transform(X)
    assert isinstance(Z, module.DataFrame)
    assert list(Z.columns) == [f"regularizedpca{i}" for i in range(4)]
    np.testing.assert_allclose(np.asarray(Z), RegularizedPCA(4).fit(X).transform(X))


def test_fit_transform_solves_once(mesh_problem, monkeypatch):
    laplacian, X = mesh_problem
    model = RegularizedPCA(8, laplacian=laplacian, solver="dense")
    calls = []
    original = _solvers.solve_problem
    monkeypatch.setattr(_solvers, "solve_problem",
                        lambda *a, **k: calls.append(1) or original(*a, **k))
    Z = model.fit_transform(X)
    assert len(calls) == 1
    np.testing.assert_allclose(Z, model.transform(X))


# --- a fit is a function of its parameters and X ----------------------------------------
@pytest.fixture(scope="module")
def large_mesh():
    """A bumpy icosphere with 2562 vertices (past the dense solver) and pose-like data."""
    from conftest import sphere_poses

    return sphere_poses(4, seed=21, n_poses=4)


@pytest.mark.parametrize("solver", ["dense", "lanczos", "arpack", "auto", "krylov"])
def test_fit_does_not_depend_on_earlier_fits(large_mesh, solver):
    V, F, laplacian, X = large_mesh
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    A = dict(n_components=12, mu=0.1, solver=solver, random_state=0, center=False)
    other = np.random.default_rng(22).normal(size=(7, fresh.n_vertices))
    first = RegularizedPCA(laplacian=fresh, **A).fit(X)
    for params in [dict(n_components=40, mu=3.0), dict(n_components=5, mu=0.0),
                   dict(n_components=0.9, mu=1e-3)]:
        RegularizedPCA(laplacian=fresh, solver="auto", random_state=1, **params).fit(other)
    again = RegularizedPCA(laplacian=fresh, **A).fit(X)
    alone = RegularizedPCA(laplacian=Laplacian(laplacian.stiffness, laplacian.mass), **A).fit(X)
    expected = {"dense": "dense", "lanczos": "lanczos", "arpack": "arpack", "auto": "lanczos",
                "krylov": "krylov"}
    for model in (first, again):
        assert model.solver_ == alone.solver_ == expected[solver]
        if solver in ("dense", "lanczos", "arpack", "auto"):
            np.testing.assert_array_equal(model.components_, alone.components_)
            np.testing.assert_array_equal(model.explained_variance_, alone.explained_variance_)
        else:
            np.testing.assert_allclose(model.components_, alone.components_, atol=1e-7)
        assert model.prior_scale_ == alone.prior_scale_


def test_a_fitted_default_model_is_small():
    import gc
    import tracemalloc

    X = np.random.default_rng(23).normal(size=(20, 1000))
    gc.collect()
    tracemalloc.start()
    model = RegularizedPCA().fit(X)  # the dense solver, on the path Laplacian
    gc.collect()
    held, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert model.solver_ == "dense"
    assert held < 2 * 2**20, held  # components_ alone are 160 kB
    assert model.laplacian_.nbytes < 2**20


# --- the Gaussian model -------------------------------------------------------------
@pytest.mark.parametrize("n_components", [2, 5, 12])
def test_mu_zero_is_probabilistic_pca(n_components):
    # 12 features, 60 samples: the data rank is 12.
    rng = np.random.default_rng(30)
    X = rng.normal(size=(60, 12)) @ rng.normal(size=(12, 12)) + rng.normal(size=12)
    model = RegularizedPCA(n_components, mu=0.0).fit(X)
    pca = PCA(n_components, svd_solver="full").fit(X)
    assert model.noise_variance_ == pytest.approx(pca.noise_variance_, rel=1e-8, abs=1e-12)
    np.testing.assert_allclose(model.score_samples(X), pca.score_samples(X), rtol=1e-8)
    assert model.score(X) == pytest.approx(pca.score(X), rel=1e-8)
    np.testing.assert_allclose(model.get_covariance(), pca.get_covariance(), rtol=1e-8,
                               atol=1e-10)
    np.testing.assert_allclose(model.get_precision(), pca.get_precision(), rtol=1e-7,
                               atol=1e-8 * np.abs(pca.get_precision()).max())


def small_gaussian_problem(mesh_problem=None):
    rng = np.random.default_rng(31)
    if mesh_problem is None:
        t = np.linspace(0, 1, 30)
        X = np.array([np.sin(2 * np.pi * (t - s)) for s in rng.uniform(size=8)])
        return None, X + 0.1 * rng.normal(size=X.shape)
    laplacian, X = mesh_problem
    return laplacian, X + 0.01 * rng.normal(size=X.shape)


@pytest.mark.parametrize("on_mesh", [False, True])
@pytest.mark.parametrize("keep_constants", [True, False])
def test_score_samples_is_the_gaussian_log_density(mesh_problem, on_mesh, keep_constants):
    from scipy.stats import multivariate_normal

    laplacian, X = small_gaussian_problem(mesh_problem if on_mesh else None)
    model = RegularizedPCA(6, mu=0.5, laplacian=laplacian, keep_constants=keep_constants,
                           solver="dense").fit(X)
    cov = model.get_covariance()
    Y = X[:3] + 0.05
    expected = multivariate_normal(model.mean_, cov).logpdf(Y)
    np.testing.assert_allclose(model.score_samples(Y), expected, rtol=1e-8)
    np.testing.assert_allclose(model.get_precision() @ cov, np.eye(len(cov)), atol=1e-6)
    op = model.covariance_operator()
    V = np.random.default_rng(32).normal(size=(len(cov), 3))
    np.testing.assert_allclose(op @ V, cov @ V, atol=1e-10 * np.abs(cov).max())


def dense_noise_variance(model, laplacian, X):
    """The mean discarded eigenvalue of the dense regularized covariance."""
    n_features = X.shape[1]
    Xc = X - model.mean_
    C = Xc.T @ Xc / (len(X) - 1)
    inv_sqrt = 1 / np.sqrt(laplacian.mass)
    L = laplacian.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    sqrt_mass = np.sqrt(laplacian.mass)
    M = (sqrt_mass[:, None] * C * sqrt_mass[None, :]
         + model.mu * model.prior_scale_ * np.linalg.pinv(L, rcond=1e-10, hermitian=True))
    return (np.trace(M) - model.explained_variance_.sum()) / (n_features - model.n_components_)


def test_noise_variance_is_the_mean_discarded_eigenvalue(mesh_problem, large_mesh):
    laplacian, X = mesh_problem
    model = RegularizedPCA(10, mu=0.3, laplacian=laplacian).fit(X)
    assert model.noise_variance_ == pytest.approx(dense_noise_variance(model, laplacian, X),
                                                  rel=1e-9)
    # Past 1000 vertices trace(W^+) is estimated: within 2% of the dense value here.
    _, _, laplacian, X = large_mesh
    model = RegularizedPCA(20, mu=0.3, laplacian=laplacian, center=False,
                           random_state=0).fit(X)
    assert model.noise_variance_ == pytest.approx(dense_noise_variance(model, laplacian, X),
                                                  rel=0.02)


def test_sample_has_the_model_covariance():
    laplacian, X = small_gaussian_problem()
    model = RegularizedPCA(5, mu=0.5, solver="dense").fit(X)
    draws = model.sample(20000, random_state=0)
    assert draws.shape == (20000, X.shape[1])
    cov = model.get_covariance()
    error = np.linalg.norm(np.cov(draws, rowvar=False) - cov) / np.linalg.norm(cov)
    assert error < 0.05
    # The mean within 5 standard errors of each entry's mean over the draws.
    assert np.all(np.abs(draws.mean(axis=0) - model.mean_) < 5 * np.sqrt(np.diag(cov) / 20000))
    np.testing.assert_array_equal(model.sample(3, random_state=1),
                                  model.sample(3, random_state=1))
    with pytest.raises(ValueError, match="n_samples"):
        model.sample(0)


def test_complete_keeps_float32_and_the_exact_model_is_the_default(mesh_problem):
    laplacian, X = small_gaussian_problem(mesh_problem)
    model = RegularizedPCA(4, mu=0.05, laplacian=laplacian, center=False).fit(X)
    Y = X[:3].copy()
    Y[:, :30] = np.nan
    exact, std = model.complete(Y, return_std=True)
    np.testing.assert_array_equal(exact, model.complete(Y, covariance="exact"))
    assert np.abs(exact - model.complete(Y, covariance="truncated")).max() > 1e-6
    filled, std32 = model.complete(Y.astype(np.float32), return_std=True)
    assert filled.dtype == np.float32 and std32.dtype == np.float32
    np.testing.assert_allclose(filled, exact, rtol=1e-5, atol=1e-6)
    draws = model.sample_completions(Y.astype(np.float32), 2, random_state=0)
    assert draws.dtype == np.float32 and draws.shape == (2, 3, X.shape[1])
    # A row with nothing missing is returned as it is.
    np.testing.assert_array_equal(model.complete(X[:2]), X[:2])


def test_complete_refuses_bad_options(mesh_problem):
    laplacian, X = small_gaussian_problem(mesh_problem)
    model = RegularizedPCA(4, mu=0.05, laplacian=laplacian, center=False).fit(X)
    Y = X[:1].copy()
    Y[0, :10] = np.nan
    with pytest.raises(ValueError, match="covariance must be"):
        model.complete(Y, covariance="full")
    for bad in (-1.0, np.nan, "0.1", True, 10**400):
        with pytest.raises(ValueError, match="noise_variance must be"):
            model.complete(Y, noise_variance=bad)
    # Any real number: a Fraction is its float.
    np.testing.assert_array_equal(model.complete(Y, noise_variance=Fraction(1, 10)),
                                  model.complete(Y, noise_variance=0.1))
    with pytest.raises(ValueError, match="needs covariance='exact'"):
        model.complete(Y, covariance="truncated", noise_variance=0.1)
    with pytest.raises(ValueError, match="n_draws"):
        model.sample_completions(Y, 0)
    bare = pickle.loads(pickle.dumps(model))
    bare._data_factor = None
    with pytest.warns(UserWarning, match="no training data factor"):
        fallback = bare.complete(Y)
    np.testing.assert_array_equal(fallback, model.complete(Y, covariance="truncated"))
    for call in (lambda: bare.complete(Y, noise_variance=0.1),
                 lambda: bare.sample_completions(Y)):
        with pytest.raises(ValueError, match="no training data factor"):
            call()


def test_complete_and_fit_refuse_bad_input():
    X = np.random.default_rng(34).normal(size=(6, 20))
    model = RegularizedPCA(3, mu=0.1).fit(X)
    with pytest.raises(ValueError, match="20 features"):
        model.complete(np.full((1, 19), np.nan))
    with pytest.raises(ValueError, match="infinity"):
        model.complete(np.full((1, 20), np.inf))
    with pytest.raises(ValueError, match="NaN"):
        RegularizedPCA(3).fit(np.full((6, 20), np.nan))


def test_the_likelihood_chooses_the_number_of_modes():
    # Five smooth modes and isotropic noise: the held-out likelihood peaks at 5.
    from sklearn.model_selection import GridSearchCV

    rng = np.random.default_rng(35)
    t = np.linspace(0, 1, 50)
    modes = np.array([np.cos(np.pi * k * t) for k in range(1, 6)])
    X = (rng.normal(size=(300, 5)) * [5, 4, 3, 2.5, 2]) @ modes
    X += rng.normal(size=X.shape)
    search = GridSearchCV(RegularizedPCA(mu=0.0), {"n_components": list(range(1, 16))}, cv=5)
    assert search.fit(X).best_params_ == {"n_components": 5}


# --- surfaces in several pieces ------------------------------------------------------
@pytest.fixture(scope="module")
def three_spheres():
    """Three disjoint spheres of radii 1, 0.5 and 0.25, and data that move them apart."""
    from conftest import bumpy, icosphere

    parts, faces, offset = [], [], 0
    for k, (radius, level) in enumerate([(1.0, 2), (0.5, 1), (0.25, 1)]):
        V, F = icosphere(level)
        parts.append(bumpy(V, seed=k) * radius + 3.0 * k)
        faces.append(F + offset)
        offset += len(V)
    V, F = np.vstack(parts), np.vstack(faces)
    laplacian = igl_laplacian(V, F)
    rng = np.random.default_rng(36)
    labels = laplacian.component_labels
    # The large sphere moves least: vertex order is not the order of the variances.
    spread = np.array([0.1, 2.0, 1.0])[labels]
    X = np.vstack([V[:, 0] + rng.normal(size=3)[labels] * spread
                   + 0.05 * rng.normal(size=len(V)) for _ in range(6)])
    return laplacian, X


def proper_prior_limit(laplacian, X, mu, n_components, eps=1e-6):
    """Leading eigenpairs of ``G G^T + t (L + eps I)^-1``, the proper prior, densely."""
    model = RegularizedPCA(n_components, mu=mu, laplacian=laplacian, solver="dense").fit(X)
    sqrt_mass = np.sqrt(laplacian.mass)
    G = ((X - X.mean(axis=0)) * sqrt_mass).T / np.sqrt(len(X) - 1)
    L = laplacian.stiffness.toarray() / np.outer(sqrt_mass, sqrt_mass)
    t = mu * model.prior_scale_
    M = G @ G.T + t * np.linalg.inv(L + eps * np.eye(len(L)))
    values, vectors = np.linalg.eigh(M)
    components = (vectors[:, ::-1][:, :n_components] / sqrt_mass[:, None]).T
    return model, components, G


@pytest.mark.parametrize("n_components", [2, 3, 5])
def test_kept_constants_are_the_limit_of_the_proper_prior(three_spheres, n_components):
    laplacian, X = three_spheres
    model, reference, G = proper_prior_limit(laplacian, X, 0.1, n_components)
    assert model.n_constants_ == min(n_components, 3)
    # The same functions (up to sign), in the same order, to first order in eps.
    overlap = np.abs(np.sum(model.components_ * laplacian.mass * reference, axis=1))
    np.testing.assert_allclose(overlap, 1.0, atol=1e-3)
    # The kept constants carry the sample variance along them, in decreasing order.
    kept = model.components_[:model.n_constants_]
    sample_variance = np.sum(((kept * laplacian.mass) @ (X - X.mean(axis=0)).T) ** 2,
                             axis=1) / (len(X) - 1)
    np.testing.assert_allclose(model.explained_variance_[:model.n_constants_], sample_variance,
                               rtol=1e-10)
    assert np.all(np.diff(model.explained_variance_[:model.n_constants_]) <= 0)
    assert model.explained_variance_ratio_[0] > 0.5  # not an indicator of a still piece


def test_signs_do_not_depend_on_rounding_for_antisymmetric_modes():
    lap = path_laplacian(40)
    x = np.linspace(-1, 1, 40)
    X = np.array([np.sin(np.pi * x) * a + np.cos(np.pi * x / 2) * b
                  for a, b in np.random.default_rng(37).normal(size=(6, 2))])
    for solver in ["dense", "arpack"]:
        model = RegularizedPCA(6, mu=0.5, laplacian=lap, solver=solver, random_state=0).fit(X)
        rows = model.components_
        magnitude = np.abs(rows)
        first = np.argmax(magnitude >= (1 - 1e-6) * magnitude.max(axis=1, keepdims=True), axis=1)
        assert np.all(rows[np.arange(len(rows)), first] > 0)
        if solver == "dense":
            dense = rows
    np.testing.assert_allclose(rows, dense, atol=1e-6)


def test_verbose_prints_the_stages(capsys):
    X = np.random.default_rng(38).normal(size=(6, 1200))
    lap = path_laplacian(1200)
    RegularizedPCA(5, mu=0.1, laplacian=lap, random_state=0).fit(X)
    assert capsys.readouterr().out == ""
    RegularizedPCA(5, mu=0.1, laplacian=lap, random_state=0, verbose=1).fit(X)
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == [
        "[RegularizedPCA] factorization (cached on the Laplacian)",
        "[RegularizedPCA] lambda_1 (cached on the Laplacian)",
        "[RegularizedPCA] eigen solve, 5 components (lanczos)"]
    RegularizedPCA(5, mu=0.1, laplacian=lap, random_state=0, verbose=2).fit(X)
    assert "[Lanczos]" in capsys.readouterr().out
    RegularizedPCA(5, mu=0.1, laplacian=lap, solver="arpack", random_state=0, verbose=2).fit(X)
    assert "operator applications" in capsys.readouterr().out
    RegularizedPCA(5, mu=0.1, laplacian=lap, solver="krylov", random_state=0, verbose=2).fit(X)
    assert "x the tolerance" in capsys.readouterr().out


# --- properties on random small meshes ----------------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def random_surface(seed, n_vertices):
    """A random height field over a Delaunay triangulation of random points."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    xy = rng.uniform(size=(n_vertices, 2))
    F = Delaunay(xy).simplices
    V = np.column_stack([xy, 0.3 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])])
    X = rng.normal(size=(5, n_vertices)) + np.sin(4 * V[:, 0])
    return V, F, X


def fit_on(V, F, X, mu):
    from skrpca import cotangent_laplacian

    laplacian = cotangent_laplacian((V, F))
    return RegularizedPCA(4, mu=mu, laplacian=laplacian, solver="dense").fit(X), laplacian


def same_up_to_sign(A, B, atol):
    signs = np.sign(np.sum(A * B, axis=1))[:, None]
    np.testing.assert_allclose(A, signs * B, atol=atol)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_vertices=st.integers(12, 60),
       mu=st.sampled_from([0.0, 0.3, 5.0]))
def test_properties_on_random_meshes(seed, n_vertices, mu):
    V, F, X = random_surface(seed, n_vertices)
    model, laplacian = fit_on(V, F, X, mu)
    mass = laplacian.mass
    P = model.components_
    np.testing.assert_allclose(P @ (mass[:, None] * P.T), np.eye(len(P)), atol=1e-8)
    R = model.inverse_transform(model.transform(X))
    np.testing.assert_allclose(model.inverse_transform(model.transform(R)), R, atol=1e-8)
    scale = max(np.abs(P).max(), 1.0)
    # Relabelling the vertices (V and F together) relabels the components.
    perm = np.random.default_rng(seed).permutation(n_vertices)
    inverse = np.argsort(perm)
    relabelled, _ = fit_on(V[perm], inverse[F], X[:, perm], mu)
    same_up_to_sign(relabelled.components_, P[:, perm], 1e-6 * scale)
    # A rigid motion changes nothing.
    angle = 0.7
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                         [0, 0, 1]])
    moved, _ = fit_on(V @ rotation.T + [1.0, -2.0, 0.5], F, X, mu)
    same_up_to_sign(moved.components_, P, 1e-6 * scale)
    # Scaling the shape by c scales the mass by c^2: the components by 1/c, the
    # variances by c^2, the projections not at all (mu is dimensionless).
    c = 2.5
    scaled, _ = fit_on(c * V, F, X, mu)
    same_up_to_sign(c * scaled.components_, P, 1e-6 * scale)
    np.testing.assert_allclose(scaled.explained_variance_, c**2 * model.explained_variance_,
                               rtol=1e-6, atol=1e-9 * c**2 * model.explained_variance_.max())
    np.testing.assert_allclose(scaled.inverse_transform(scaled.transform(X)), R, atol=1e-6)


def test_a_fitted_model_survives_joblib(tmp_path, mesh_problem):
    import joblib

    laplacian, X = mesh_problem
    model = RegularizedPCA(5, mu=0.1, laplacian=laplacian).fit(X)
    joblib.dump(model, tmp_path / "model.joblib")
    loaded = joblib.load(tmp_path / "model.joblib")
    np.testing.assert_array_equal(loaded.transform(X), model.transform(X))
    np.testing.assert_array_equal(loaded.score_samples(X), model.score_samples(X))


def test_default_solver_on_a_round_sphere_matches_dense():
    # Past 1000 vertices "auto" is block Lanczos; the sphere's repeated eigenvalues are
    # where a Krylov space from a narrow block falls short without its check.
    V, F = make_icosphere(4)
    laplacian = igl_laplacian(V, F)
    X = np.vstack([V.T * (1 + 0.1 * i) for i in range(3)])
    dense = RegularizedPCA(10, laplacian=laplacian, solver="dense").fit(X)
    model = RegularizedPCA(10, laplacian=laplacian).fit(X)
    assert model.solver_ == "lanczos"
    np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                               rtol=1e-10)
    np.testing.assert_allclose(model.inverse_transform(model.transform(X)),
                               dense.inverse_transform(dense.transform(X)), atol=1e-9)


# --- units, identical rows and zero variance -------------------------------------------
@pytest.fixture(scope="module")
def signals():
    rng = np.random.default_rng(40)
    t = np.linspace(0, 1, 40)
    return np.array([np.sin(2 * np.pi * (t - s)) + 0.3 * np.cos(4 * np.pi * (t + s))
                     for s in rng.uniform(size=7)])


@pytest.mark.parametrize("mu", [0.0, 0.1])
def test_units_do_not_change_the_basis(signals, mu):
    lap = path_laplacian(signals.shape[1])
    sigma, P, s, _ = reference(lap, signals, mu, 10, center=True, keep_constants=True)
    base = RegularizedPCA(10, mu=mu, solver="dense").fit(signals)
    # A power of two is exact, so the fit is the same bit for bit.
    exact = RegularizedPCA(10, mu=mu, solver="dense").fit(signals * 2.0**-480)
    np.testing.assert_array_equal(exact.components_, base.components_)
    np.testing.assert_array_equal(exact.explained_variance_,
                                  np.ldexp(base.explained_variance_, -960))
    for c in (1e-150, 1e-80, 1e80, 1e150):
        model = RegularizedPCA(10, mu=mu, solver="dense").fit(signals * c)
        np.testing.assert_allclose(model.components_, base.components_, atol=1e-10)
        np.testing.assert_allclose(model.explained_variance_ / c**2, base.explained_variance_,
                                   rtol=1e-10, atol=1e-12 * base.explained_variance_[0])
        if mu > 0:
            np.testing.assert_allclose(model.prior_scale_ / c**2, s, rtol=1e-10)
            # Against the independent solve (past the kept constant).
            np.testing.assert_allclose(model.explained_variance_[1:] / c**2, sigma, rtol=1e-8)
            cosines = np.linalg.svd(model.components_[1:] @ (lap.mass[:, None] * P),
                                    compute_uv=False)
            np.testing.assert_allclose(cosines, 1.0, atol=1e-8)
        # The model with a remainder (fewer components than the data rank, 4).
        small, scaled = (RegularizedPCA(3, mu=mu, solver="dense").fit(signals * f)
                         for f in (1.0, c))
        np.testing.assert_allclose(scaled.noise_variance_ / c**2, small.noise_variance_,
                                   rtol=1e-9)
        np.testing.assert_allclose(scaled.score(signals * c),
                                   small.score(signals) - signals.shape[1] * np.log(c),
                                   rtol=1e-10)


@pytest.mark.parametrize("c, where", [(1e-170, "2\\*\\*-"), (1e160, "2\\*\\*1")])
def test_variances_out_of_float_range_are_an_error(signals, c, where):
    with pytest.raises(ValueError, match=f"variance of X .*{where}.* outside the range of "
                                         "float64.*multiply X by a constant"):
        RegularizedPCA(5, mu=0.1).fit(signals * c)


@pytest.mark.parametrize("n_rows", [10, 3000])
@pytest.mark.parametrize("mu", [0.0, 0.1])
def test_identical_rows_behave_as_one_row(signals, mu, n_rows):
    row = signals[:1] * 3.7 + 1e3  # an offset, so that centring rounds
    one = RegularizedPCA(6, mu=mu, solver="dense").fit(row)
    # 3,000 rows: more than the mean's rounding of rows that differ can be taken for.
    ten = RegularizedPCA(6, mu=mu, solver="dense").fit(np.repeat(row, n_rows, axis=0))
    assert ten.prior_scale_ == one.prior_scale_
    np.testing.assert_array_equal(ten.explained_variance_, one.explained_variance_)
    np.testing.assert_allclose(ten.components_, one.components_, atol=1e-12)
    # Both are the prior's basis: the leading Laplace-Beltrami eigenfunctions (DCT-II).
    _, Phi = scipy.linalg.eigh(path_laplacian(40).stiffness.toarray())
    cosines = np.linalg.svd(Phi[:, :6].T @ ten.components_.T, compute_uv=False)
    np.testing.assert_allclose(cosines, 1.0, atol=1e-8)
    assert np.all(ten.explained_variance_ratio_ == 0)


def test_small_variance_is_not_taken_for_rounding(signals):
    # Variation at 1e-9 of the offset is far above rounding (1e-16): it is data.
    X = 1e3 + 1e-6 * signals
    model = RegularizedPCA(4, mu=0.1, solver="dense").fit(X)
    Xc = X - X.mean(axis=0)
    sigma_1 = np.linalg.eigvalsh(Xc.T @ Xc / (len(X) - 1))[-1]
    lambda_1 = 4 * np.sin(np.pi / 80) ** 2
    assert model.prior_scale_ == pytest.approx(sigma_1 * lambda_1, rel=1e-6)
    assert model.explained_variance_ratio_.sum() > 0.9


@pytest.mark.parametrize("X, center", [
    (np.random.default_rng(41).normal(size=(1, 12)), True),
    (np.zeros((4, 12)), False),
    (np.repeat(np.random.default_rng(42).normal(size=(1, 12)), 10, axis=0), True),
])
def test_zero_variance(X, center):
    Y = np.random.default_rng(43).normal(size=(3, 12))
    flat = RegularizedPCA(4, mu=0.0, center=center).fit(X)
    for method in (flat.score_samples, flat.score):
        with pytest.raises(ValueError, match="no variance to floor.*mu > 0"):
            method(Y)
    for method in (flat.get_precision, flat.get_covariance, flat.sample):
        with pytest.raises(ValueError, match="no variance to floor"):
            method()
    # With a prior the model is a proper density: finite, and the Gaussian formula.
    model = RegularizedPCA(4, mu=0.1, center=center).fit(X)
    cov, precision = model.get_covariance(), model.get_precision()
    assert np.all(np.isfinite(precision))
    np.testing.assert_allclose(precision @ cov, np.eye(12), atol=1e-8)
    _, log_det = np.linalg.slogdet(cov)
    D = Y - model.mean_
    expected = -0.5 * (12 * np.log(2 * np.pi) + log_det
                       + np.einsum("ij,jk,ik->i", D, np.linalg.inv(cov), D))
    np.testing.assert_allclose(model.score_samples(Y), expected, rtol=1e-9)


def test_a_precision_past_the_float64_range_is_refused():
    # Variances down to the subnormal numbers (X in units of 1e-154) have no float64
    # inverse; in units 2**500 times larger the precision is the covariance's inverse.
    X = np.random.default_rng(44).normal(size=(5, 12))
    tiny = RegularizedPCA(3, mu=0.01).fit(X * 1e-154)
    with pytest.raises(ValueError, match="precision of this model is past the range"):
        tiny.get_precision()
    model = RegularizedPCA(3, mu=0.01).fit(X * 1e-154 * 2.0**500)
    np.testing.assert_allclose(model.get_precision() @ model.get_covariance(), np.eye(12),
                               atol=1e-8)
    # Near the top of the range it is formed where it can be held: in units 2**520
    # smaller than a reference whose precision is 2**1040 times smaller.
    rows = np.random.default_rng(3).normal(size=(40, 30)).cumsum(axis=1)
    for k in (29, 30):
        fitted = [RegularizedPCA(k, mu=0.01, laplacian=path_laplacian(30), solver="dense")
                  .fit(rows * 2.0**e) for e in (-509.75, 10.25)]
        expected = np.ldexp(fitted[1].get_precision(), 1040)
        assert np.abs(expected).max() > 1e307
        np.testing.assert_allclose(fitted[0].get_precision(), expected, rtol=1e-10,
                                   atol=1e-12 * np.abs(expected).max())


# --- messages that name the fix ---------------------------------------------------------
def test_poses_array_names_poses_to_samples():
    vertices = np.random.default_rng(44).normal(size=(2, 10, 3))
    for X in (vertices, list(vertices)):
        with pytest.raises(ValueError, match=r"shape \(2, 10, 3\), like poses.*"
                                             r"poses_to_samples\(vertices\)"):
            RegularizedPCA(2).fit(X)
    with pytest.raises(ValueError, match="dim"):  # other 3-D arrays: scikit-learn's message
        RegularizedPCA(2).fit(np.zeros((2, 10, 4)))


def test_nan_points_to_complete():
    X = np.random.default_rng(45).normal(size=(6, 20))
    model = RegularizedPCA(3, mu=0.1).fit(X)
    partial = X[:2].copy()
    partial[0, 5] = np.nan
    for method in (model.transform, model.score_samples, model.score,
                   RegularizedPCA(3).fit):
        with pytest.raises(ValueError, match=r"X contains NaN.*complete\(X\).*allow_missing"):
            method(partial)
    with pytest.raises(ValueError, match="infinity"):  # not a missing value
        model.transform(np.full((1, 20), np.inf))


def test_krylov_hands_over_where_its_start_block_does_not_fit():
    # 100 rows of 30 vertices: the data span and the random functions outgrow the
    # basis' capacity (29 vectors), and the fit hands over to block Lanczos.
    X = np.random.default_rng(4).normal(size=(100, 30))
    laplacian = path_laplacian(30)
    model = RegularizedPCA(10, mu=0.1, laplacian=laplacian, keep_constants=False,
                           solver="krylov", random_state=0).fit(X)
    reference = RegularizedPCA(10, mu=0.1, laplacian=laplacian, keep_constants=False,
                               solver="dense").fit(X)
    assert model.solver_ == "lanczos"
    np.testing.assert_allclose(model.explained_variance_, reference.explained_variance_,
                               rtol=1e-8)


def test_iterative_solvers_and_a_complete_basis():
    # Block Lanczos, the Krylov basis and ARPACK compute fewer functions than the
    # problem's dimension: a complete basis asked of them is an error naming the
    # solver asked; a variance fraction that only the complete basis holds warns.
    rng = np.random.default_rng(5)
    X = rng.normal(size=(50, 10))
    for solver in ("lanczos", "krylov", "arpack"):
        with pytest.raises(ValueError, match=f"solver='{solver}' computes fewer functions"):
            RegularizedPCA(laplacian=path_laplacian(10), solver=solver).fit(X)
    X = rng.normal(size=(50, 42))
    with pytest.warns(UserWarning, match="needs the complete basis") as record:
        model = RegularizedPCA(0.999, mu=100.0, laplacian=path_laplacian(42),
                               keep_constants=False, solver="lanczos").fit(X)
    assert record[0].filename == __file__
    assert model.n_components_ == 41
    assert model.explained_variance_ratio_.sum() < 0.999
