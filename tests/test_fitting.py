"""The shared pieces of a fit against dense formulas."""

import numpy as np
import pytest

from skrpca import Laplacian, path_laplacian
from skrpca._fitting import (
    _check_laplacian,
    _data_spectrum,
    _log_likelihood,
    _model_variances,
    _noise_variance,
    _prepare,
    _prepare_scaled,
)


@pytest.fixture(scope="module")
def weighted_path():
    mass = np.random.default_rng(0).uniform(0.5, 1.5, 30)
    return Laplacian(path_laplacian(30).stiffness, mass)


def dense_pinv(laplacian):
    """``L^+`` of ``L = A^(-1/2) W A^(-1/2)`` by a dense eigendecomposition."""
    root = 1.0 / np.sqrt(laplacian.mass)
    values, vectors = np.linalg.eigh(root[:, None] * laplacian.stiffness.toarray() * root)
    inverse = np.where(values > 1e-10 * values.max(), 1.0 / np.maximum(values, 1e-300), 0.0)
    return (vectors * inverse) @ vectors.T


def test_prepare_is_the_weighted_covariance(weighted_path):
    X = np.random.default_rng(1).normal(size=(8, 30)) * 1e90
    mean, G, total, scale = _prepare(X, weighted_path, center=True)
    np.testing.assert_array_equal(mean, X.mean(axis=0))
    Y = (X - X.mean(axis=0)) * np.sqrt(weighted_path.mass)
    covariance = Y.T @ Y / (len(X) - 1)
    np.testing.assert_allclose(G @ G.T, covariance, rtol=1e-10, atol=1e-12 * covariance.max())
    assert total == pytest.approx(np.trace(covariance), rel=1e-12)
    sigma_1 = np.linalg.eigvalsh(covariance)[-1]
    assert scale == pytest.approx(sigma_1 * weighted_path._lambda_1(), rel=1e-10)
    # In units of 2**k, exactly: a power of two that brings max |X| into [0.5, 1).
    _, G_scaled, total_scaled, _, k = _prepare_scaled(X, weighted_path, center=True)
    assert 0.5 <= np.abs(np.ldexp(X, k)).max() < 1
    np.testing.assert_array_equal(np.ldexp(G_scaled, -k), G)
    assert np.ldexp(total_scaled, -2 * k) == total


def test_the_factor_of_many_rows_has_the_same_gram():
    G = np.random.default_rng(2).normal(size=(5, 40))  # 40 rows of 5 vertices, as columns
    values, F = _data_spectrum(G)
    np.testing.assert_allclose(F @ F.T, G @ G.T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(values, np.linalg.eigvalsh(G @ G.T)[::-1], rtol=1e-12)
    assert F.shape[1] <= 5 and F.flags.f_contiguous
    np.testing.assert_allclose(F.T @ F, np.diag(np.sum(F**2, axis=0)), atol=1e-10)
    wide = G[:, :3]  # no more rows than vertices: G itself
    values, F = _data_spectrum(wide)
    assert F is wide
    np.testing.assert_allclose(values[:3], np.linalg.eigvalsh(wide.T @ wide)[::-1])


def test_the_noise_is_the_mean_discarded_eigenvalue(weighted_path):
    rng = np.random.default_rng(3)
    G = rng.normal(size=(30, 4))
    t = 0.7
    M = G @ G.T + t * dense_pinv(weighted_path)
    eigenvalues = np.linalg.eigvalsh(M)[::-1]
    for n in (1, 5, 12):
        noise = _noise_variance(weighted_path, t, float(np.sum(G**2)), eigenvalues[:n])
        assert noise == pytest.approx(eigenvalues[n:].mean(), rel=1e-10)
    assert _noise_variance(weighted_path, t, 1.0, np.ones(30)) == 0.0
    # At t = 0 a basis past the data rank leaves no remainder: what the sum of the kept
    # eigenvalues rounds to against the total is none, not that over the few left.
    data = np.linalg.eigvalsh(G @ G.T)[::-1]
    total = float(np.sum(G**2))
    for n in (4, 20, 29):
        kept = np.concatenate([data[:4], np.zeros(n - 4)])
        assert _noise_variance(weighted_path, 0.0, total * (1 + 1e-15), kept) == 0.0
    assert _noise_variance(weighted_path, 0.0, total, data[:3]) == pytest.approx(
        data[3] / 27, rel=1e-10)


def test_the_log_likelihood_is_the_gaussian_density(weighted_path):
    rng = np.random.default_rng(4)
    mass = weighted_path.mass
    n = len(mass)
    # A-orthonormal components P (rows): P A P^T = I.
    Q = np.linalg.qr(rng.normal(size=(n, 6)))[0]
    P = (Q / np.sqrt(mass)[:, None]).T
    variances, noise = np.array([5.0, 3.0, 2.0, 1.0, 0.5, 0.4]), 0.1
    covariance = (P.T * variances) @ P + noise * (np.diag(1.0 / mass) - P.T @ P)
    X = rng.normal(size=(7, n))
    Z = (X * mass) @ P.T
    squared = (X**2) @ mass
    _, log_det = np.linalg.slogdet(covariance)
    expected = -0.5 * (n * np.log(2 * np.pi) + log_det
                       + np.einsum("ij,ij->i", X @ np.linalg.inv(covariance), X))
    np.testing.assert_allclose(_log_likelihood(squared, Z, variances, noise, weighted_path),
                               expected, rtol=1e-10)
    # In any units: the variances and the rows scaled together.
    c = 1e-120
    np.testing.assert_allclose(
        _log_likelihood(squared * c**2, Z * c, variances * c**2, noise * c**2,
                        weighted_path), expected - n * np.log(c), rtol=1e-10)


def test_model_variances_are_floored():
    variances, noise = _model_variances(np.array([4.0, 1.0, 0.2]), 0.5)
    np.testing.assert_array_equal(variances, [4.0, 1.0, 0.5])
    assert noise == 0.5
    variances, noise = _model_variances(np.array([4.0, 0.0]), 0.0)
    assert noise == np.finfo(float).eps * 4.0
    np.testing.assert_array_equal(variances, [4.0, noise])


def test_a_laplacian_of_another_size_is_refused(weighted_path):
    assert _check_laplacian(weighted_path, 30) is weighted_path
    default = _check_laplacian(None, 12)
    assert (default.stiffness != path_laplacian(12).stiffness).nnz == 0
    np.testing.assert_array_equal(default.mass, np.ones(12))
    # The path's known spectrum: 4 sin^2(pi k / 24), k = 0 .. 11.
    np.testing.assert_allclose(np.linalg.eigvalsh(default.stiffness.toarray()),
                               4 * np.sin(np.pi * np.arange(12) / 24) ** 2, atol=1e-12)
    with pytest.raises(ValueError, match="n_features=31 columns but the laplacian has 30"):
        _check_laplacian(weighted_path, 31)


def test_a_hand_over_to_arpack_that_fails_names_the_solver_asked(monkeypatch):
    from skrpca import RegularizedPCA, _solvers
    from skrpca._operators import ConvergenceError

    def fails(*args, **kwargs):
        raise ConvergenceError("ARPACK did not converge for 38 eigenpairs (30 converged); "
                               "raise tol or use solver='dense'.")

    monkeypatch.setattr(_solvers, "solve_arpack", fails)
    X = np.random.default_rng(3).normal(size=(5, 40))
    # 38 of 39 functions beside the constant: more than block Lanczos holds.
    with pytest.raises(ConvergenceError, match=r"solver='lanczos' could not hold these 38 "
                       r"functions \(of a problem of dimension 39\) and handed them to ARPACK: "
                       r"ARPACK did not converge"):
        RegularizedPCA(39, mu=0.1, laplacian=path_laplacian(40), solver="lanczos").fit(X)
