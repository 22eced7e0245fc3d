"""Shared test geometry: small meshes, and Laplacians built by libigl (not by the package)."""

import numpy as np
import pytest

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
