"""Completion under the exact Gaussian and the truncated model, against dense conditionals."""

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
from sklearn.model_selection import GroupKFold
from conftest import igl_laplacian

from skrpca import RegularizedPCA, RegularizedPCACV, patch_around
from skrpca import _gaussian


# --- an independent reference: the dense Gaussian, built from the definitions ------
def dense_model(laplacian, X, center):
    """``C``, ``W^+`` (pinv in the A inner product), the mean and the piece indicators."""
    W = laplacian.stiffness.toarray()
    mass = laplacian.mass
    inv_sqrt = 1 / np.sqrt(mass)
    pinv = np.linalg.pinv(W * inv_sqrt[:, None] * inv_sqrt, rcond=1e-10, hermitian=True)
    W_pinv = pinv * inv_sqrt[:, None] * inv_sqrt
    mean = X.mean(axis=0) if center else np.zeros(X.shape[1])
    Xc = X - mean
    C = Xc.T @ Xc / max(len(X) - 1, 1)
    labels = laplacian.component_labels
    indicators = np.stack([labels == c for c in range(labels.max() + 1)], axis=1) * 1.0
    return C, W_pinv, mean, indicators


def kriging(C, W_pinv, mean, indicators, t, x, noise=0.0):
    """Mean and covariance of ``x`` given its finite entries, exactly in the flat limit.

    ``x = mean + N c + z``, ``z ~ N(0, C + t W^+)``, ``c`` with a flat prior
    (universal kriging: the generalized least-squares ``c``), the pieces with
    no observation left out. Returns the unknown indices (the missing ones,
    or all the live ones with noise), their mean and covariance.
    """
    observed = ~np.isnan(x)
    live = indicators[observed].sum(axis=0) > 0
    vertices = indicators[:, live].sum(axis=1) > 0
    o = np.flatnonzero(observed)
    u = np.flatnonzero(vertices & ~observed) if noise == 0 else np.flatnonzero(vertices)
    N = indicators[:, live]
    S = C + t * W_pinv
    K = np.linalg.inv(S[np.ix_(o, o)] + noise * np.eye(len(o)))
    gram = N[o].T @ K @ N[o]
    r = x[o] - mean[o]
    c = np.linalg.solve(gram, N[o].T @ K @ r)
    gain = S[np.ix_(u, o)] @ K
    mean_u = mean[u] + N[u] @ c + gain @ (r - N[o] @ c)
    spread = N[u] - gain @ N[o]
    cov_u = S[np.ix_(u, u)] - gain @ S[np.ix_(o, u)] + spread @ np.linalg.solve(gram, spread.T)
    return u, mean_u, cov_u


def flat_limit(C, W_pinv, mean, indicators, t, x, eps):
    """The plain conditional with the constants' prior variance ``1 / eps``."""
    observed = ~np.isnan(x)
    o, m = np.flatnonzero(observed), np.flatnonzero(~observed)
    S = C + t * W_pinv + indicators @ indicators.T / eps
    return mean[m] + S[np.ix_(m, o)] @ np.linalg.solve(S[np.ix_(o, o)], x[o] - mean[o])


def poses(V, seed, n_poses=3):
    rng = np.random.default_rng(seed)
    return np.vstack([(V * (1 + 0.1 * rng.normal(size=3))).T
                      + 0.05 * np.sin(3 * V[:, [rng.integers(3)]]).T for _ in range(n_poses)])


@pytest.fixture(scope="module", params=["open", "pieces"])
def surface(request, small_mesh, two_spheres):
    V, F = small_mesh if request.param == "open" else two_spheres
    return V, igl_laplacian(V, F)


def patterns(V, laplacian, rng):
    """A random 40%, a patch of 15% and 6 landmarks, as NaN masks."""
    n = len(V)
    scattered = rng.random(n) < 0.4
    patch = patch_around(V, int(rng.integers(n)), 0.15)
    landmarks = np.ones(n, dtype=bool)
    labels = laplacian.component_labels
    for c in range(labels.max() + 1):  # one landmark or more on each piece
        landmarks[rng.choice(np.flatnonzero(labels == c), 3, replace=False)] = False
    return {"scattered": scattered, "patch": patch, "landmarks": landmarks}


# --- the conditional mean and standard deviation -----------------------------------
@pytest.mark.parametrize("center", [False, True])
@pytest.mark.parametrize("mu", [1e-3, 0.1, 10.0])
def test_complete_is_the_dense_conditional(surface, center, mu):
    V, laplacian = surface
    X = poses(V, 0)
    model = RegularizedPCA(4, mu=mu, laplacian=laplacian, center=center, solver="dense").fit(X)
    C, W_pinv, mean, N = dense_model(laplacian, X, center)
    t = mu * model.prior_scale_
    rng = np.random.default_rng(1)
    x = poses(V, 2, 1)[0]
    for name, missing in patterns(V, laplacian, rng).items():
        partial = np.where(missing, np.nan, x)
        u, mean_u, cov_u = kriging(C, W_pinv, mean, N, t, partial)
        completed, std = model.complete(partial[None], return_std=True)
        scale = np.abs(mean_u).max()
        np.testing.assert_allclose(completed[0, u], mean_u, rtol=0, atol=1e-8 * scale,
                                   err_msg=name)
        np.testing.assert_allclose(std[0, u], np.sqrt(np.diag(cov_u)), rtol=1e-8,
                                   err_msg=name)
        np.testing.assert_array_equal(completed[0, ~missing], x[~missing])
        assert np.all(std[0, ~missing] == 0)
        # The mean alone (from the operator's factor when few vertices are observed).
        np.testing.assert_allclose(model.complete(partial[None])[0, u], mean_u, rtol=0,
                                   atol=1e-8 * scale, err_msg=name)


@pytest.mark.parametrize("unit", [1e-120, 3.0, 1e120])
def test_completion_follows_the_units_of_x(small_mesh, unit):
    # A fit in other units completes in those units: the mean and the standard
    # deviation scale with them, against the dense conditional in the first units.
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    X = poses(V, 0)
    C, W_pinv, mean, N = dense_model(laplacian, X, False)
    model = RegularizedPCA(4, mu=0.1, laplacian=laplacian, center=False,
                           solver="dense").fit(X * unit)
    x = poses(V, 2, 1)[0]
    missing = patch_around(V, 7, 0.15)
    partial = np.where(missing, np.nan, x)
    u, mean_u, cov_u = kriging(C, W_pinv, mean, N, 0.1 * model.prior_scale_ / unit**2,
                               partial)
    completed, std = model.complete(partial[None] * unit, return_std=True)
    np.testing.assert_allclose(completed[0, u] / unit, mean_u, rtol=0,
                               atol=1e-8 * np.abs(mean_u).max())
    np.testing.assert_allclose(std[0, u] / unit, np.sqrt(np.diag(cov_u)), rtol=1e-7)


@pytest.mark.parametrize("noise", [0.0, 1e-12])
def test_completion_at_a_prior_weight_below_the_normal_numbers(small_mesh, noise):
    # X in units of 2**-500 at a small mu: the prior weight mu * prior_scale_ is
    # subnormal, held to about 1e-12 relative. The completion, its standard
    # deviation and its draws are those of X itself in these units.
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    X = poses(V, 0)
    unit = 2.0**-500
    model = RegularizedPCA(4, mu=1e-12, laplacian=laplacian, solver="dense").fit(X)
    small = RegularizedPCA(4, mu=1e-12, laplacian=laplacian, solver="dense").fit(X * unit)
    assert 0 < small._prior_weight < np.finfo(float).tiny
    partial = np.where(patch_around(V, 7, 0.15), np.nan, poses(V, 2, 1)[0])[None]
    completed, std = model.complete(partial, return_std=True, noise_variance=noise)
    tiny, tiny_std = small.complete(partial * unit, return_std=True,
                                    noise_variance=noise * unit**2)
    np.testing.assert_allclose(tiny / unit, completed, rtol=1e-9)
    np.testing.assert_allclose(tiny_std / unit, std, rtol=1e-9)
    draws = model.sample_completions(partial, 3, noise_variance=noise, random_state=0)
    tiny_draws = small.sample_completions(partial * unit, 3, noise_variance=noise * unit**2,
                                          random_state=0)
    np.testing.assert_allclose(tiny_draws / unit, draws, rtol=1e-9)


@pytest.mark.filterwarnings("error::scipy.linalg.LinAlgWarning")
@pytest.mark.parametrize("length", [1e-16, 1e16])
def test_completion_does_not_follow_the_length_unit_of_the_mesh(small_mesh, length):
    # W^+ in the A inner product and t = mu * prior_scale_ are free of the mesh's
    # length unit, so the model is: a patch hidden and all but a few vertices
    # hidden complete alike, the mean alone and with its standard deviation, and
    # no system on the way is ill-conditioned by the unit.
    V, F = small_mesh
    X = poses(V, 0)
    x = poses(V, 2, 1)[0]
    few = np.ones(len(V), dtype=bool)
    few[::9] = False
    for missing in (patch_around(V, 7, 0.15), few):
        partial = np.where(missing, np.nan, x)[None]
        results = []
        for scale in (1.0, length):
            model = RegularizedPCA(4, mu=0.1, laplacian=igl_laplacian(V * scale, F),
                                   center=False, solver="dense").fit(X)
            results.append((model.complete(partial), *model.complete(partial,
                                                                       return_std=True)))
        for expected, got in zip(results[0], results[1]):
            np.testing.assert_allclose(got, expected, rtol=1e-10,
                                       atol=1e-10 * np.abs(expected).max())


def test_the_flat_prior_is_the_limit_of_a_large_prior_variance(surface):
    V, laplacian = surface
    X = poses(V, 3)
    model = RegularizedPCA(4, mu=0.05, laplacian=laplacian, center=False, solver="dense").fit(X)
    C, W_pinv, mean, N = dense_model(laplacian, X, False)
    x = poses(V, 4, 1)[0]
    partial = np.where(patch_around(V, 0, 0.3), np.nan, x)
    completed = model.complete(partial[None])[0, np.isnan(partial)]
    t = 0.05 * model.prior_scale_
    errors = [np.abs(flat_limit(C, W_pinv, mean, N, t, partial, eps) - completed).max()
              for eps in (1e-3, 1e-4, 1e-5)]
    # The gap closes linearly in eps (to rounding, which grows as 1 / eps).
    assert errors[0] > 5 * errors[1] > 25 * errors[2]
    assert errors[2] < 1e-5 * np.abs(completed).max()


def test_a_piece_with_no_observed_entry_gets_the_mean(two_spheres, tmp_path):
    V, F = two_spheres
    laplacian = igl_laplacian(V, F)
    X = poses(V, 5)
    model = RegularizedPCA(4, mu=0.01, laplacian=laplacian, center=True, solver="dense").fit(X)
    labels = laplacian.component_labels
    x = poses(V, 6, 1)[0]
    partial = x.copy()
    partial[labels == 1] = np.nan          # the second sphere, wholly
    partial[patch_around(V, 0, 0.1)] = np.nan  # and a patch of the first
    with pytest.warns(UserWarning, match="no observed entry") as record:
        completed, std = model.complete(partial[None], return_std=True)
    assert record[0].filename == __file__  # the warning names the caller's line
    with pytest.warns(UserWarning, match="no observed entry") as record:
        model.sample_completions(partial[None], 2, random_state=0)
    assert record[0].filename == __file__
    # Also through the blocks of a memory map and a search's chosen model.
    path = tmp_path / "partial.npy"
    np.save(path, partial[None])
    search = RegularizedPCACV((4,), (0.01,), laplacian=laplacian, cv=GroupKFold(2),
                              solver="dense").fit(X, groups=np.arange(len(X)) % 2)
    for call in (lambda: model.complete(np.load(path, mmap_mode="r")),
                 lambda: search.complete(partial[None]),
                 lambda: search.sample_completions(partial[None], random_state=0)):
        with pytest.warns(UserWarning, match="no observed entry") as record:
            call()
        assert record[0].filename == __file__
    np.testing.assert_array_equal(completed[0, labels == 1], model.mean_[labels == 1])
    assert np.all(std[0, labels == 1] == np.inf)
    u, mean_u, cov_u = kriging(*dense_model(laplacian, X, True), 0.01 * model.prior_scale_,
                               partial)
    assert np.all(labels[u] == 0)
    np.testing.assert_allclose(completed[0, u], mean_u, atol=1e-8 * np.abs(mean_u).max())
    np.testing.assert_allclose(std[0, u], np.sqrt(np.diag(cov_u)), rtol=1e-8)
    # Landmarks on the first sphere only: its fill from the operator's factor.
    landmarks = np.full(len(V), np.nan)
    chosen = np.flatnonzero(labels == 0)[::17]
    landmarks[chosen] = x[chosen]
    u, mean_u, _ = kriging(*dense_model(laplacian, X, True), 0.01 * model.prior_scale_,
                           landmarks)
    with pytest.warns(UserWarning, match="no observed entry"):
        completed = model.complete(landmarks[None])
    np.testing.assert_allclose(completed[0, u], mean_u, atol=1e-8 * np.abs(mean_u).max())
    np.testing.assert_array_equal(completed[0, labels == 1], model.mean_[labels == 1])
    with pytest.warns(UserWarning, match="no observed entry"):
        nothing = model.complete(np.full((1, len(V)), np.nan))
    np.testing.assert_array_equal(nothing[0], model.mean_)


# --- the two limits -------------------------------------------------------------------
def harmonic_fill(laplacian, x):
    W = laplacian.stiffness.toarray()
    m = np.isnan(x)
    filled = x.copy()
    filled[m] = -np.linalg.solve(W[np.ix_(m, m)], W[np.ix_(m, ~m)] @ x[~m])
    return filled


def test_large_mu_tends_to_the_harmonic_fill(small_mesh):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    X = poses(V, 7)
    x = poses(V, 8, 1)[0]
    partial = np.where(patch_around(V, 5, 0.2), np.nan, x)
    reference = harmonic_fill(laplacian, partial)
    m = np.isnan(partial)
    gaps = []
    for mu in (1e2, 1e4, 1e6):
        model = RegularizedPCA(4, mu=mu, laplacian=laplacian, center=False,
                               solver="dense").fit(X)
        gaps.append(np.abs(model.complete(partial[None])[0, m] - reference[m]).max())
    assert gaps[0] > 50 * gaps[1] > 2500 * gaps[2]


def test_mu_zero_is_the_limit_of_small_mu(small_mesh):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    X = poses(V, 9, 4)
    x = poses(V, 10, 1)[0]
    partial = np.where(patch_around(V, 11, 0.2), np.nan, x)
    m = np.isnan(partial)

    def fill(mu):
        return RegularizedPCA(4, mu=mu, laplacian=laplacian, center=False,
                              solver="dense").fit(X).complete(partial[None])[0, m]

    at_zero = fill(0.0)
    gaps = [np.abs(fill(mu) - at_zero).max() for mu in (1e-6, 1e-8)]
    assert gaps[0] > 50 * gaps[1]
    assert gaps[1] < 1e-5 * np.abs(at_zero).max()
    # Its definition: the fit of the data span to the observed part in the energy of
    # W (the Schur complement S), then the harmonic completion of what it leaves.
    W = laplacian.stiffness.toarray()
    o = ~m
    S = W[np.ix_(o, o)] - W[np.ix_(o, m)] @ np.linalg.solve(W[np.ix_(m, m)], W[np.ix_(m, o)])
    U = X.T
    values, vectors = np.linalg.eigh(0.5 * (S + S.T))
    half = vectors * np.sqrt(np.clip(values, 0, None))
    a = np.linalg.lstsq(half.T @ U[o], half.T @ x[o], rcond=1e-10)[0]
    harmonic = harmonic_fill(laplacian, np.where(m, np.nan, x - U @ a))
    np.testing.assert_allclose(at_zero, (U @ a + harmonic)[m], atol=1e-7 * np.abs(at_zero).max())


@pytest.mark.parametrize("center", [False, True])
def test_few_observed_vertices(small_mesh, center):
    # One observed vertex: the flat constant takes its whole residual, for every mu
    # (its harmonic extension is that constant, which has no energy); both ways of
    # conditioning (the mean only, and with the covariance) give it.
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    X = poses(V, 21, 4)
    x = poses(V, 22, 1)[0]
    one = np.full(len(V), np.nan)
    one[5] = x[5]
    for mu in (0.0, 1e-14, 1e-2):
        model = RegularizedPCA(4, mu=mu, laplacian=laplacian, center=center,
                               solver="dense").fit(X)
        expected = model.mean_ + (x[5] - model.mean_[5])
        np.testing.assert_allclose(model.complete(one[None])[0], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(model.complete(one[None], return_std=True)[0][0],
                                   expected, rtol=0, atol=1e-12)
    # Two and three: mu = 0 is the limit of small mu, the dense conditional there.
    model = RegularizedPCA(4, mu=0.0, laplacian=laplacian, center=center,
                           solver="dense").fit(X)
    dense = dense_model(laplacian, X, center)
    for chosen in ([3, 40], [3, 40, 77]):
        partial = np.full(len(V), np.nan)
        partial[chosen] = x[chosen]
        u, mean_u, _ = kriging(*dense, 1e-9 * model.prior_scale_, partial)
        for completed in (model.complete(partial[None])[0],
                          model.complete(partial[None], return_std=True)[0][0]):
            np.testing.assert_allclose(completed[u], mean_u, rtol=0,
                                       atol=1e-6 * np.abs(mean_u).max())


# --- noisy observations -------------------------------------------------------------
@pytest.mark.parametrize("center", [False, True])
def test_noisy_observations_are_the_dense_conditional(surface, center):
    V, laplacian = surface
    X = poses(V, 12)
    model = RegularizedPCA(4, mu=0.02, laplacian=laplacian, center=center, solver="dense").fit(X)
    C, W_pinv, mean, N = dense_model(laplacian, X, center)
    t = 0.02 * model.prior_scale_
    x = poses(V, 13, 1)[0]
    partial = np.where(patch_around(V, 3, 0.25), np.nan, x)
    for noise in (1e-4, 1e-2):
        u, mean_u, cov_u = kriging(C, W_pinv, mean, N, t, partial, noise=noise)
        completed, std = model.complete(partial[None], return_std=True, noise_variance=noise)
        assert len(u) == len(V)
        np.testing.assert_allclose(completed[0, u], mean_u, atol=1e-8 * np.abs(mean_u).max())
        np.testing.assert_allclose(std[0, u], np.sqrt(np.diag(cov_u)), rtol=1e-8)
    exact = model.complete(partial[None])
    gaps = [np.abs(model.complete(partial[None], noise_variance=s2) - exact).max()
            for s2 in (1e-6, 1e-8)]
    assert gaps[0] > 50 * gaps[1] and gaps[1] < 1e-5 * np.abs(exact).max()
    # Far below the rounding of the data the noisy model is the exact one, to rounding:
    # the fit's residual is not formed as a difference that t / noise would magnify.
    _, exact_std = model.complete(partial[None], return_std=True)
    for s2 in (1e-30, 1e-100, 1e-300):
        completed, std = model.complete(partial[None], return_std=True, noise_variance=s2)
        np.testing.assert_allclose(completed, exact, rtol=0, atol=1e-12 * np.abs(exact).max())
        missing = np.isnan(partial)
        np.testing.assert_allclose(std[0, missing], exact_std[0, missing], rtol=1e-10)


def test_noisy_observations_at_mu_zero(surface):
    V, laplacian = surface
    X = poses(V, 22)
    model = RegularizedPCA(4, mu=0.0, laplacian=laplacian, center=True, solver="dense").fit(X)
    C, W_pinv, mean, N = dense_model(laplacian, X, True)
    x = poses(V, 23, 1)[0]
    partial = np.where(patch_around(V, 4, 0.25), np.nan, x)
    u, mean_u, cov_u = kriging(C, W_pinv, mean, N, 0.0, partial, noise=1e-3)
    completed, std = model.complete(partial[None], return_std=True, noise_variance=1e-3)
    np.testing.assert_allclose(completed[0, u], mean_u, atol=1e-8 * np.abs(mean_u).max())
    np.testing.assert_allclose(std[0, u], np.sqrt(np.diag(cov_u)), rtol=1e-8)
    # The limit of small mu.
    near = RegularizedPCA(4, mu=1e-9, laplacian=laplacian, center=True, solver="dense").fit(X)
    gap = np.abs(near.complete(partial[None], noise_variance=1e-3) - completed).max()
    assert gap < 1e-5 * np.abs(completed).max()
    draws = model.sample_completions(partial[None], 4000, noise_variance=1e-3,
                                     random_state=0)[:, 0, u]
    error = np.linalg.norm(np.cov(draws, rowvar=False) - cov_u) / np.linalg.norm(cov_u)
    assert error < 0.05


def data_span_std(X, indicators, observed, noise):
    """At mu = 0 with noisy observations: the standard deviation of each entry of
    ``mean + U a + N c`` (``a ~ N(0, I)``, ``c`` flat) given the observed entries with
    independent noise of variance ``noise``, from the posterior precision of ``(a, c)``."""
    Q, values, _ = np.linalg.svd((X - X.mean(axis=0)).T / np.sqrt(len(X) - 1),
                                 full_matrices=False)
    keep = values > 1e-10 * values[0]  # U a has the law of U_r b, U_r of U's rank
    U = Q[:, keep] * values[keep]
    basis = np.hstack([U, indicators])
    prior = np.r_[np.ones(U.shape[1]), np.zeros(indicators.shape[1])]
    precision = basis[observed].T @ basis[observed] / noise + np.diag(prior)
    # std_i = ||L^-1 b_i|| for precision = L L^T: no cancellation.
    root = np.linalg.cholesky(precision)
    return np.linalg.norm(scipy.linalg.solve_triangular(root, basis.T, lower=True), axis=0)


def test_noisy_observations_at_mu_zero_in_both_limits(two_spheres):
    # At mu = 0 a row is mean_ + U a + a constant on each piece. Far below the data's
    # variance the noise leaves the least-squares fit of [U_o, N_o] to the observed
    # residual; far above it, a keeps its prior mean 0 and each piece's constant is
    # the mean residual of its observed entries. Both in float64, no NaN.
    V, F = two_spheres
    laplacian = igl_laplacian(V, F)
    X = poses(V, 24)
    model = RegularizedPCA(4, mu=0.0, laplacian=laplacian, center=True, solver="dense").fit(X)
    C, W_pinv, mean, N = dense_model(laplacian, X, True)
    x = poses(V, 25, 1)[0]
    partial = np.where(patch_around(V, 4, 0.25), np.nan, x)
    o = ~np.isnan(partial)
    r = partial[o] - mean[o]
    U = (X - mean).T / np.sqrt(len(X) - 1)
    basis = np.hstack([U, N])
    fit = basis @ np.linalg.lstsq(basis[o], r, rcond=None)[0]
    completed, std = model.complete(partial[None], return_std=True, noise_variance=1e-20)
    np.testing.assert_allclose(completed[0], mean + fit, rtol=0, atol=1e-8)
    np.testing.assert_allclose(std[0], data_span_std(X, N, o, 1e-20), rtol=1e-6)
    level = N @ ((N[o].T @ r) / N[o].sum(axis=0))
    completed, std = model.complete(partial[None], return_std=True, noise_variance=1e17)
    np.testing.assert_allclose(completed[0], mean + level, rtol=0, atol=1e-8)
    np.testing.assert_allclose(std[0], data_span_std(X, N, o, 1e17), rtol=1e-6)


def test_a_noise_past_float64_in_the_data_units_is_refused_at_mu_zero(small_mesh):
    # At mu = 0 any noise is resolved (the observations fix the data span), but one
    # whose ratio to the squared scale of the data is not a float64 number cannot be.
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    model = RegularizedPCA(4, mu=0.0, laplacian=laplacian, solver="dense").fit(
        1e-6 * poses(V, 26))
    partial = np.where(patch_around(V, 4, 0.25), np.nan, 1e-6 * poses(V, 27, 1)[0])
    std = model.complete(partial[None], return_std=True, noise_variance=1e280)[1]
    _, _, _, N = dense_model(laplacian, 1e-6 * poses(V, 26), True)
    np.testing.assert_allclose(
        std[0], data_span_std(1e-6 * poses(V, 26), N, ~np.isnan(partial), 1e280), rtol=1e-6)
    for call in (model.complete, model.sample_completions):
        with pytest.raises(ValueError, match="noise_variance=1e.300 is too large for data"):
            call(partial[None], noise_variance=1e300)


@pytest.mark.parametrize("noise, match", [(5e-324, "too small"), (1e12, "too large")])
def test_a_noise_the_factorization_cannot_resolve_is_refused(small_mesh, noise, match):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    model = RegularizedPCA(4, mu=0.01, laplacian=laplacian, solver="dense").fit(poses(V, 26))
    partial = np.where(patch_around(V, 4, 0.25), np.nan, poses(V, 27, 1)[0])
    with pytest.raises(ValueError, match=f"noise_variance=.* is {match} against"):
        model.complete(partial[None], noise_variance=noise)


# --- draws ----------------------------------------------------------------------------
@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_draws_have_the_conditional_covariance(small_mesh, noise):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    X = poses(V, 14)
    model = RegularizedPCA(4, mu=0.1, laplacian=laplacian, center=True, solver="dense").fit(X)
    x = poses(V, 15, 1)[0]
    partial = np.where(patch_around(V, 7, 0.3), np.nan, x)
    u, mean_u, cov_u = kriging(*dense_model(laplacian, X, True), 0.1 * model.prior_scale_,
                               partial, noise=noise)
    draws = model.sample_completions(np.vstack([partial, partial]), 20000,
                                     noise_variance=noise, random_state=0)
    assert draws.shape == (20000, 2, len(V))
    for row in range(2):
        sample = draws[:, row, u]
        error = np.linalg.norm(np.cov(sample, rowvar=False) - cov_u) / np.linalg.norm(cov_u)
        assert error < 0.05
        spread = np.sqrt(np.diag(cov_u))
        assert np.all(np.abs(sample.mean(axis=0) - mean_u) < 5 * spread / np.sqrt(20000))
    if noise == 0:
        assert np.all(draws[:, :, ~np.isnan(partial)] == x[~np.isnan(partial)])
    # The two rows are drawn independently.
    assert np.abs(np.corrcoef(draws[:, 0, u[0]], draws[:, 1, u[0]])[0, 1]) < 0.05
    np.testing.assert_array_equal(
        model.sample_completions(partial[None], 3, random_state=1),
        model.sample_completions(partial[None], 3, random_state=1))


def test_sparse_factor_draws_and_inverse_diagonal():
    rng = np.random.default_rng(16)
    n = 60
    B = scipy.sparse.random(n, n, density=0.05, random_state=16)
    matrix = scipy.sparse.csr_matrix(B @ B.T + scipy.sparse.diags(rng.uniform(0.5, 1, n)))
    factor = _gaussian._SparseFactor(matrix)
    inverse = np.linalg.inv(matrix.toarray())
    np.testing.assert_allclose(factor.inverse_diagonal(), np.diag(inverse), rtol=1e-10)

    class Identity:  # draws of the identity's columns: the map itself
        def standard_normal(self, shape):
            return np.eye(*shape)

    root = factor.draw(n, Identity())
    np.testing.assert_allclose(root @ root.T, inverse, atol=1e-12 * np.abs(inverse).max())
    with pytest.raises(ValueError, match="not positive"):
        _gaussian._SparseFactor(scipy.sparse.csr_matrix(-matrix.toarray()))


def test_a_posterior_for_the_mean_only_refuses_its_covariance(small_mesh):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    U = poses(V, 21).T
    observed = np.zeros(len(V), dtype=bool)
    observed[::20] = True
    posterior = _gaussian.condition(
        laplacian.stiffness.tocsr(), U, 0.1, observed, U[observed, :1].T,
        pinned=laplacian._factor(), indicators=np.ones((len(V), 1)))
    exact = _gaussian.condition(laplacian.stiffness.tocsr(), U, 0.1, observed,
                                U[observed, :1].T)
    np.testing.assert_allclose(posterior.mean, exact.mean, atol=1e-10)
    with pytest.raises(RuntimeError, match="mean only"):
        posterior.variance()
    with pytest.raises(RuntimeError, match="mean only"):
        posterior.sample(1, np.random.default_rng(0))


def test_the_variance_estimate_of_large_blocks(small_mesh, monkeypatch):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    X = poses(V, 17)
    model = RegularizedPCA(4, mu=0.5, laplacian=laplacian, center=False, solver="dense").fit(X)
    partial = np.where(patch_around(V, 2, 0.6), np.nan, poses(V, 18, 1)[0])
    _, exact = model.complete(partial[None], return_std=True)
    monkeypatch.setattr(_gaussian, "EXACT_VARIANCE_MAX", 10)
    _, estimate = model.complete(partial[None], return_std=True)
    m = np.isnan(partial)
    relative = estimate[0, m] ** 2 / exact[0, m] ** 2 - 1
    # Of the sparse part, sqrt(2 / 200) = 10% relative; of the whole variance less.
    assert np.sqrt(np.mean(relative**2)) < 0.1
    assert 0.01 < np.sqrt(np.mean(relative**2))


def test_rows_sharing_a_pattern_share_one_factorization(small_mesh, monkeypatch):
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    model = RegularizedPCA(3, mu=0.1, laplacian=laplacian, center=False).fit(poses(V, 19))
    built = []
    original = _gaussian._SparseFactor.__init__

    def counting(self, matrix):
        built.append(matrix.shape)
        original(self, matrix)

    monkeypatch.setattr(_gaussian._SparseFactor, "__init__", counting)
    Y = poses(V, 20, 2)
    Y[:, patch_around(V, 0, 0.2)] = np.nan
    Y[1, :5] = np.nan
    model.complete(np.vstack([Y, Y]))
    assert len(built) == 2


def test_live_vertices():
    labels = np.array([0, 0, 1, 1, 2])
    observed = np.array([False, True, False, False, True])
    np.testing.assert_array_equal(_gaussian.live_vertices(labels, observed),
                                  [True, True, False, False, True])


def test_patterns_group_the_rows_by_their_missing_entries():
    missing = np.array([[True, False, False],
                        [False, False, False],
                        [True, False, False],
                        [False, True, True]])
    groups = _gaussian.patterns(missing)
    assert len(groups) == 3
    for pattern, rows in groups:
        np.testing.assert_array_equal(missing[rows], np.repeat(pattern[None], len(rows), 0))
    assert sorted(tuple(rows) for _, rows in groups) == [(0, 2), (1,), (3,)]


# --- the truncated model --------------------------------------------------------------
def dense_conditional(model, x):
    """Posterior mean and std of the missing entries of ``x`` from ``get_covariance``."""
    cov = model.get_covariance()
    missing = np.isnan(x)
    o, m = ~missing, missing
    gain = np.linalg.solve(cov[np.ix_(o, o)], cov[np.ix_(o, m)]).T
    mean = model.mean_[m] + gain @ (x[o] - model.mean_[o])
    variance = np.diag(cov[np.ix_(m, m)] - gain @ cov[np.ix_(o, m)])
    return mean, np.sqrt(variance)


@pytest.mark.parametrize("mu", [0.0, 0.01])
def test_complete_truncated_from_few_entries_of_a_model_without_remainder(small_mesh, mu):
    # The default n_components at mu = 0 (the data rank) leaves no remainder: its
    # noise variance is 0, floored. From fewer observed entries than components the
    # conditional is still the dense one to rounding.
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    rng = np.random.default_rng(35)
    X = poses(V, 36, 2) + 0.01 * rng.normal(size=(6, len(V)))
    model = RegularizedPCA(6 if mu == 0 else 20, mu=mu, laplacian=laplacian,
                           solver="dense").fit(X)
    x = poses(V, 37, 1)[0]
    for count in (1, 3, 5):
        partial = np.full(len(V), np.nan)
        chosen = rng.choice(len(V), count, replace=False)
        partial[chosen] = x[chosen]
        mean, spread = dense_conditional(model, partial)
        completed, std = model.complete(partial[None], return_std=True,
                                        covariance="truncated")
        missing = np.isnan(partial)
        np.testing.assert_allclose(completed[0, missing], mean, rtol=0,
                                   atol=1e-9 * np.abs(mean).max())
        # (a standard deviation left by nearly the whole prior's cancels: to the
        # rounding of the prior's)
        prior = np.sqrt(np.diag(model.get_covariance())).max()
        np.testing.assert_allclose(std[0, missing], spread, rtol=1e-8, atol=1e-8 * prior)


def test_complete_truncated_past_the_data_rank_is_the_model_at_the_rank(small_mesh):
    # At mu = 0 the components past the data rank (5) have the noise variance and no
    # more: the model of 12 components is the Gaussian of the model of 5, and so is
    # its conditional from 8 observed entries (fewer than 12, more than 5).
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    rng = np.random.default_rng(38)
    X = poses(V, 39, 2) + 0.01 * rng.normal(size=(6, len(V)))
    at_rank = RegularizedPCA(5, mu=0.0, laplacian=laplacian, solver="dense").fit(X)
    past = RegularizedPCA(12, mu=0.0, laplacian=laplacian, solver="dense").fit(X)
    assert past.noise_variance_ == at_rank.noise_variance_
    x = poses(V, 40, 1)[0]
    partial = np.full(len(V), np.nan)
    chosen = rng.choice(len(V), 8, replace=False)
    partial[chosen] = x[chosen]
    expected, expected_std = at_rank.complete(partial[None], return_std=True,
                                              covariance="truncated")
    completed, std = past.complete(partial[None], return_std=True, covariance="truncated")
    np.testing.assert_allclose(completed, expected, rtol=0, atol=1e-10 * np.abs(x).max())
    np.testing.assert_allclose(std, expected_std, rtol=1e-10)


@pytest.mark.parametrize("mu, n_components", [(0.0, 3), (0.5, 8)])
def test_complete_truncated_is_its_gaussian_conditional(small_mesh, mu, n_components):
    # (at mu = 0 below the data rank, 5, so that the remainder has variance)
    V, F = small_mesh
    laplacian = igl_laplacian(V, F)
    rng = np.random.default_rng(33)
    X = poses(V, 31, 2) + 0.01 * rng.normal(size=(6, len(V)))
    model = RegularizedPCA(n_components, mu=mu, laplacian=laplacian, solver="dense").fit(X)
    Y = X[:4] + 0.01 * rng.normal(size=X[:4].shape)
    Y[0, :40] = np.nan
    Y[1, rng.choice(Y.shape[1], 60, replace=False)] = np.nan
    Y[2, :40] = np.nan  # the pattern of row 0 again
    Y[3] = np.nan
    full = X[4:6].copy()
    completed, std = model.complete(np.vstack([Y, full]), return_std=True,
                                    covariance="truncated")
    for row in range(3):
        mean, spread = dense_conditional(model, Y[row])
        missing = np.isnan(Y[row])
        np.testing.assert_allclose(completed[row, missing], mean, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(std[row, missing], spread, rtol=1e-6)
        np.testing.assert_array_equal(completed[row, ~missing], Y[row, ~missing])
        assert np.all(std[row, ~missing] == 0)
    np.testing.assert_allclose(completed[3], model.mean_)
    np.testing.assert_allclose(std[3], np.sqrt(np.diag(model.get_covariance())))
    np.testing.assert_array_equal(completed[4:], full)
    np.testing.assert_array_equal(model.complete(Y, covariance="truncated"), completed[:4])
