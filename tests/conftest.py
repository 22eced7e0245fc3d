"""Shared test geometry: small meshes built here, independently of the package."""

import numpy as np
import pytest


def icosphere(level):
    """Unit icosphere: the icosahedron subdivided ``level`` times, projected to the sphere."""
    phi = (1 + 5**0.5) / 2
    V = np.array(
        [[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0],
         [0, -1, phi], [0, 1, phi], [0, -1, -phi], [0, 1, -phi],
         [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]], dtype=float)
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(level):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        midpoints = V[unique].mean(axis=1)
        midpoints /= np.linalg.norm(midpoints, axis=1, keepdims=True)
        m = len(V) + inverse.reshape(3, -1).T  # midpoint of edges 01, 12, 20
        a, b, c = F.T
        F = np.concatenate([
            np.stack([a, m[:, 0], m[:, 2]], 1), np.stack([b, m[:, 1], m[:, 0]], 1),
            np.stack([c, m[:, 2], m[:, 1]], 1), m])
        V = np.vstack([V, midpoints])
    return V, F


def bumpy(V, amplitude=0.15, seed=0):
    """Scale each vertex radially by a smooth random field (breaks the symmetry)."""
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(4, 3))
    field = sum(np.sin(3 * V @ d) for d in directions) / 4
    return V * (1 + amplitude * field)[:, None]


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
