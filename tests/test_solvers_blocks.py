"""The block linear algebra the Krylov solvers share, against numpy."""

import numpy as np
import pytest
from conftest import dense_operator

from skrpca._operators import project_out
from skrpca._solvers import _blocks


@pytest.mark.parametrize("t, data", [(0.7, True), (0.7, False), (0.0, True)])
@pytest.mark.parametrize("forced", ["constants", "data", None])
def test_block_operator_applies_the_projected_operator(sphere_problem, forced, t, data):
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    F = {"constants": null, "data": np.linalg.qr(np.hstack([G, null]))[0], None: None}[forced]
    G = G if data else None
    M = dense_operator(laplacian, G, t, F)
    Q = project_out(F, np.random.default_rng(8).standard_normal((len(M), 4)))
    operator = _blocks._BlockOperator(laplacian, G, t, F, 4)
    assert operator.in_range == (forced is not None and t > 0)
    scale = np.abs(dense_operator(laplacian, G, t, None)).max()  # M is 0 for G in F, t 0
    for _ in range(2):  # the buffers are reused from call to call
        np.testing.assert_allclose(operator(Q), M @ Q, atol=1e-12 * scale)


@pytest.mark.parametrize("kind, near_orthogonal", [
    ("orthogonal columns of unequal norms", True),
    ("condition number 1e4", False),
])
@pytest.mark.parametrize("in_place", [False, True])
def test_cholesky_qr_matches_householder_qr(kind, near_orthogonal, in_place):
    rng = np.random.default_rng(3)
    U = np.linalg.qr(rng.standard_normal((500, 4)))[0]
    if near_orthogonal:  # one pass: the scaled Gram matrix is the identity to rounding
        W = U * np.array([1.0, 10.0, 0.1, 3.0])
    else:
        V = np.linalg.qr(rng.standard_normal((4, 4)))[0]
        W = U @ np.diag(np.geomspace(1.0, 1e-4, 4)) @ V.T
    W = np.asfortranarray(W)
    assert _blocks._near_orthogonal(W.T @ W) == near_orthogonal
    out = W.copy(order="F") if in_place else np.empty_like(W, order="F")
    R = _blocks._cholesky_qr(out if in_place else W, out, np.empty_like(W, order="F"))
    np.testing.assert_allclose(out.T @ out, np.eye(4), atol=1e-14)
    np.testing.assert_allclose(out @ R, W, atol=1e-14 * np.abs(W).max())
    householder = np.linalg.qr(W)[1]
    signs = np.sign(np.diag(householder))[:, None]
    np.testing.assert_allclose(R, signs * householder, rtol=1e-10, atol=1e-14)


def _symmetric(values, rng):
    Q = np.linalg.qr(rng.standard_normal((len(values), len(values))))[0]
    return (Q * values) @ Q.T


@pytest.mark.filterwarnings("error")  # no overflow or underflow along the way
@pytest.mark.parametrize("kind", ["random", "random, 1e150", "random, 1e-160",
                                  "triple eigenvalues", "a tenfold top value",
                                  "two diagonal blocks", "diagonal", "spread 1e12"])
@pytest.mark.parametrize("k", [3, 40, 200])
def test_leading_eigh_matches_numpy(kind, k):
    rng = np.random.default_rng(5)
    m = 200
    if kind.startswith("random"):
        A = rng.standard_normal((m, m))
        # (at these scales the squares of the entries leave float64)
        H = (A + A.T) * float(kind.split(", ")[1]) if "," in kind else A + A.T
    elif kind == "triple eigenvalues":
        H = _symmetric(np.repeat(np.arange(m // 4, 0, -1), 4)[:m] * 1.0, rng)
    elif kind == "a tenfold top value":
        H = _symmetric(np.concatenate([np.ones(10), rng.random(m - 10) * 0.5]), rng)
    elif kind == "two diagonal blocks":  # the tridiagonal form splits
        H = np.zeros((m, m))
        for start, stop in [(0, 120), (120, m)]:
            A = rng.standard_normal((stop - start, stop - start))
            H[start:stop, start:stop] = A + A.T
    elif kind == "diagonal":  # every part of the tridiagonal form is one value
        H = np.diag(rng.random(m))
    else:
        H = _symmetric(np.concatenate([[1e12], rng.random(m - 1)]), rng)
    values, vectors = _blocks.leading_eigh(H, k)
    expected, expected_vectors = np.linalg.eigh(H)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(values, expected[::-1][:k], rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(vectors.T @ vectors, np.eye(k), atol=1e-13)
    residual = np.linalg.norm(H @ vectors - vectors * values, axis=0)
    assert residual.max() <= 1e-13 * scale
    # The vectors lie in numpy's leading eigenspace (repeated values: any basis of it).
    inside = expected_vectors[:, expected >= values[-1] - 1e-8 * scale]
    np.testing.assert_allclose(np.linalg.norm(inside.T @ vectors, axis=0), 1.0, atol=1e-10)


@pytest.mark.parametrize("failing", ["dsterf", "dstein"])
def test_leading_eigh_falls_back_to_bisection_where_lapack_fails(monkeypatch, failing):
    rng = np.random.default_rng(6)
    A = rng.standard_normal((120, 120))
    H = A + A.T
    real = getattr(_blocks.lapack, failing)
    # What LAPACK gives back where it fails: info > 0, the values or vectors unfinished.
    monkeypatch.setattr(_blocks.lapack, failing,
                        lambda *args: (np.zeros_like(real(*args)[0]), 1))
    values, vectors = _blocks.leading_eigh(H, 30)
    np.testing.assert_allclose(values, np.linalg.eigvalsh(H)[::-1][:30], rtol=1e-12)
    np.testing.assert_allclose(np.abs(vectors.T @ np.linalg.eigh(H)[1][:, ::-1][:, :30]),
                               np.eye(30), atol=1e-8)
