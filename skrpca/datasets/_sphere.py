"""Icospheres: the standard test surface with a known spectrum."""

import numpy as np
from sklearn.utils import check_random_state

from .._validation import check_int

__all__ = ["make_icosphere"]


def _icosahedron():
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
    return V / np.linalg.norm(V, axis=1, keepdims=True), F


def make_icosphere(level, *, bumps=0.0, random_state=None):
    """A unit icosphere: the icosahedron subdivided ``level`` times.

    Each subdivision splits every triangle into four at its edge midpoints,
    which are pushed onto the sphere, so level ``k`` has
    ``10 * 4**k + 2`` vertices (10,242 at level 5, 655,362 at level 8). The
    eigenvalues of the Laplace-Beltrami operator of the unit sphere are
    ``l (l + 1)`` with multiplicity ``2 l + 1``.

    Parameters
    ----------
    level : int
        Number of subdivisions, from 0 (the icosahedron) to 9.
    bumps : float, default=0.0
        Amplitude of a smooth random radial displacement (the radius becomes
        ``1 + bumps * f`` with ``|f| <= 1``), which breaks the symmetry and
        the eigenvalue multiplicities.
    random_state : int, RandomState instance or None, default=None
        Seeds the displacement.

    Returns
    -------
    vertices : ndarray of shape (n_vertices, 3)
    faces : ndarray of shape (n_faces, 3)
        Consistently oriented (outward normals).

    Examples
    --------
    >>> from skrpca.datasets import make_icosphere
    >>> V, F = make_icosphere(2)
    >>> V.shape, F.shape
    ((162, 3), (320, 3))
    """
    level = check_int(level, "level", minimum=0, maximum=9)
    if isinstance(bumps, bool) or not isinstance(bumps, (int, float, np.number)):
        raise TypeError(f"bumps must be a real number, got {type(bumps).__name__}.")
    if not np.isfinite(bumps) or not 0 <= bumps < 1:
        raise ValueError(f"bumps must be in [0, 1), got {bumps}.")
    V, F = _icosahedron()
    for _ in range(level):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        midpoints = V[unique].mean(axis=1)
        midpoints /= np.linalg.norm(midpoints, axis=1, keepdims=True)
        m = len(V) + inverse.reshape(3, -1).T  # midpoints of edges 01, 12, 20
        a, b, c = F.T
        F = np.concatenate([
            np.stack([a, m[:, 0], m[:, 2]], 1), np.stack([b, m[:, 1], m[:, 0]], 1),
            np.stack([c, m[:, 2], m[:, 1]], 1), m])
        V = np.vstack([V, midpoints])
    if bumps > 0:
        rng = check_random_state(random_state)
        directions = rng.normal(size=(4, 3))
        field = sum(np.sin(3 * V @ d) for d in directions) / 4
        V = V * (1 + bumps * field)[:, None]
    return V, F.astype(np.int64)
