"""Shared test geometry: small meshes, and Laplacians built by libigl (not by the package)."""

import pickle
import warnings

import numpy as np
import pytest
import scipy.linalg
from sklearn.utils import check_random_state

from skrpca import _solvers, path_laplacian
from skrpca.datasets import make_icosphere


def icosphere(level):
    """Unit icosphere with ``10 * 4**level + 2`` vertices."""
    return make_icosphere(level)


def bumpy(V, amplitude=0.15, seed=0):
    """Scale each vertex radially by a smooth random field (breaks the symmetry)."""
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(4, 3))
    field = sum(np.sin(3 * V @ d) for d in directions) / 4
    return V * (1 + amplitude * field)[:, None]


def assert_valid_laplacian(lap, *, nonpositive_weights=False):
    """Finite, symmetric, positive semidefinite with zero row sums, and a positive mass.

    Checked densely and independently of ``Laplacian``'s own checks: the
    smallest eigenvalue of the stiffness from LAPACK. With
    ``nonpositive_weights`` the off-diagonal entries must also be <= 0.
    """
    import scipy.linalg

    W = lap.stiffness.toarray()
    assert np.all(np.isfinite(W)) and np.all(np.isfinite(lap.mass)) and np.all(lap.mass > 0)
    assert np.array_equal(W, W.T)
    scale = np.abs(W).max()
    np.testing.assert_allclose(W @ np.ones(len(W)), 0, atol=1e-12 * scale)
    if nonpositive_weights:
        assert np.all(W[~np.eye(len(W), dtype=bool)] <= 0)
    assert scipy.linalg.eigvalsh(W)[0] >= -1e-10 * scale


def random_positions(rng, n_rows):
    """(n_rows, 3) positions at a random scale or on a coarse lattice (coincident and
    collinear points); about half the time broken in one of the ways a caller might
    break them: a wrong width, a NaN or infinity, a wrong dtype, no rows, one dimension."""
    X = rng.normal(size=(n_rows, 3)) * 10.0 ** rng.integers(-150, 150)
    if rng.random() < 0.3:
        X = rng.integers(-1, 2, size=(n_rows, 3)).astype(float)
    damage = rng.integers(10)
    if damage == 0:
        X = X[:, : int(rng.integers(1, 3))] if rng.random() < 0.5 else np.hstack([X, X])
    elif damage == 1:
        X[rng.integers(n_rows), rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
    elif damage == 2:
        with np.errstate(over="ignore", invalid="ignore"):
            X = X.astype(rng.choice([np.float32, np.int8, complex, str]))
    elif damage == 3:
        X = X[:0]
    elif damage == 4:
        X = X.ravel()
    return X


def fuzz(build, make_arguments, check, *, count, seed):
    """Call ``build(*make_arguments(rng))`` ``count`` times: each call must either
    raise a ValueError or TypeError or return a result that passes ``check``, and
    must leave its arguments as they were. Returns how many of each there were."""
    rng = np.random.default_rng(seed)
    outcomes = {"valid": 0, "rejected": 0}
    for _ in range(count):
        arguments = make_arguments(rng)
        before = pickle.dumps(arguments)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                result = build(*arguments)
            except (ValueError, TypeError):
                outcomes["rejected"] += 1
            else:
                outcomes["valid"] += 1
                check(result)
        assert pickle.dumps(arguments) == before  # the input is not modified
    return outcomes


def exit_code(process, timeout=60):
    """The exit code of the started ``process``, or None if it has not finished within
    ``timeout`` seconds (it is then killed)."""
    process.join(timeout)
    code = process.exitcode
    if code is None:
        process.kill()
        process.join()
    return code


def igl_laplacian(V, F):
    """``Laplacian`` from libigl's cotangent matrix (negated) and Voronoi mass."""
    igl = pytest.importorskip("igl")
    from skrpca import Laplacian

    W = -igl.cotmatrix(V, F)
    M = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)
    return Laplacian(W, M.diagonal())


@pytest.fixture(scope="session")
def small_mesh():
    """A bumpy icosphere with 162 vertices and a cap cut away (an open boundary)."""
    V, F = icosphere(2)
    V = bumpy(V)
    keep_face = ~np.all(V[F][:, :, 2] > 0.7, axis=1)
    F = F[keep_face]
    used = np.unique(F)
    remap = -np.ones(len(V), dtype=int)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


@pytest.fixture(scope="session")
def two_spheres():
    """Two disjoint bumpy icospheres (two connected components)."""
    V1, F1 = icosphere(2)
    V2, F2 = icosphere(1)
    V = np.vstack([bumpy(V1), bumpy(V2, seed=1) * 0.5 + 3.0])
    F = np.vstack([F1, F2 + len(V1)])
    return V, F


def sphere_poses(level, seed, n_poses):
    """A bumpy icosphere, its libigl Laplacian and ``n_poses`` scaled copies as samples."""
    V, F = icosphere(level)
    V = bumpy(V)
    laplacian = igl_laplacian(V, F)
    rng = np.random.default_rng(seed)
    X = np.vstack([(V * (1 + 0.05 * rng.normal(size=3))).T for _ in range(n_poses)])
    return V, F, laplacian, X


# --- problems and dense references for the solvers' tests ------------------------
@pytest.fixture(scope="module")
def mesh_laplacian(small_mesh):
    return igl_laplacian(*small_mesh)


@pytest.fixture(scope="module")
def problem(mesh_laplacian, small_mesh):
    V, _ = small_mesh
    rng = np.random.default_rng(0)
    X = np.vstack([V.T * (1 + 0.1 * rng.normal()) for _ in range(3)])
    G = (X * np.sqrt(mesh_laplacian.mass)).T / np.sqrt(len(X) - 1)
    return mesh_laplacian, G


@pytest.fixture(scope="module")
def sphere_problem():
    """A bumpy icosphere of 642 vertices and three poses: room for Krylov bases."""
    _, _, laplacian, X = sphere_poses(3, seed=5, n_poses=3)
    return laplacian, (X * np.sqrt(laplacian.mass)).T / np.sqrt(len(X) - 1)


def dense_operator(laplacian, G, t, forced):
    """``Pi (G G^T + t L^+) Pi`` from numpy's pinv, independently of the package."""
    inv_sqrt = 1 / np.sqrt(laplacian.mass)
    L = laplacian.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    M = t * np.linalg.pinv(L, rcond=1e-10, hermitian=True)
    if G is not None:
        M += G @ G.T
    if forced is not None:
        Pi = np.eye(len(M)) - forced @ forced.T
        M = Pi @ M @ Pi
    return M


def leading(M, n, forced=None):
    """The ``n`` leading eigenvalues of ``M`` on the complement of ``forced``."""
    if forced is not None:
        basis = scipy.linalg.qr(forced, mode="full")[0][:, forced.shape[1]:]
        M = basis.T @ M @ basis
    return np.linalg.eigvalsh(M)[::-1][:n]


def assert_eigenpairs(M, values, vectors, reference, rtol=1e-8):
    np.testing.assert_allclose(values, reference, rtol=rtol, atol=1e-12 * reference[0])
    np.testing.assert_allclose(vectors.T @ vectors, np.eye(len(values)), atol=1e-9)
    residual = np.linalg.norm(M @ vectors - vectors * values, axis=0)
    assert np.all(residual <= 1e-8 * values[0])


@pytest.fixture(scope="module")
def round_sphere():
    """A round icosphere of 642 vertices: eigenvalues of multiplicity 3, 5 and 7 (4 + 3)."""
    return igl_laplacian(*icosphere(3))


def krylov_basis(laplacian, data, *, constants, n_random=_solvers.N_RANDOM, capacity=400,
                 rows=None):
    start = _solvers.krylov_start(laplacian, data, n_random, check_random_state(0))
    return _solvers.KrylovBasis(laplacian, start, constants=constants, capacity=capacity,
                                rows=rows)


def symmetric_problem():
    """Mirror-symmetric data on a mirror-symmetric chain of 401 features."""
    laplacian = path_laplacian(401)
    x = np.linspace(-1, 1, 401)
    rng = np.random.default_rng(2)
    X = np.array([np.cos(np.pi * k * x) * rng.normal() + 0.3 * x**2 * rng.normal()
                  for k in range(1, 5)])
    X = 0.5 * (X + X[:, ::-1])  # exactly symmetric
    return laplacian, X.T / np.sqrt(3)
