"""A Laplacian for point clouds: local Voronoi cells in estimated tangent planes."""

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ._laplacian import Laplacian
from ._validation import check_int, check_points

__all__ = ["knn_laplacian"]

# Points are processed in blocks of this many, which bounds the memory of the
# (block, n_neighbors) work arrays without costing speed.
_BLOCK = 32768

# A neighbour whose projection onto the tangent plane lies closer than this
# fraction of the neighbourhood radius to the point (it sits on the normal
# line, e.g. across a thin sheet) is ignored when building the cell.
_MIN_PROJECTED = 1e-8


def _points_of(points):
    """The (n_points, 3) array of ``points``, reading open3d clouds without importing open3d."""
    module = type(points).__module__ or ""
    if module.split(".")[0] == "open3d":
        if hasattr(points, "points"):  # open3d.geometry.PointCloud
            return np.asarray(points.points)
        if hasattr(points, "point"):  # open3d.t.geometry.PointCloud
            return points.point.positions.numpy()
    return points


def _tangent_coordinates(P, centers, neighbors):
    """Coordinates of each point's neighbours in its estimated tangent plane.

    ``centers`` are the points, ``P[neighbors]`` their neighbours. The plane is
    spanned by the two leading principal axes of the neighbourhood (the point
    and its neighbours); coordinates are taken relative to the point. Returns
    ``x, y`` of shape (n_centers, n_neighbors).
    """
    offsets = P[neighbors] - centers[:, None, :]
    centered = offsets - offsets.sum(axis=1, keepdims=True) / (neighbors.shape[1] + 1)
    covariance = np.matmul(centered.transpose(0, 2, 1), centered)
    _, axes = np.linalg.eigh(covariance)  # ascending eigenvalues
    planar = np.matmul(offsets, axes[:, :, [2, 1]])
    return planar[:, :, 0], planar[:, :, 1]


def _shift(a, count, step):
    """``a[:, (j + step) % count]`` for the first ``count[r]`` entries of each row."""
    rows = np.arange(a.shape[0])
    b = np.empty_like(a)
    if step == 1:
        b[:, :-1] = a[:, 1:]
        b[rows, count - 1] = a[:, 0]
    else:
        b[:, 1:] = a[:, :-1]
        b[:, 0] = a[rows, count - 1]
    return b


def _compact(arrays, keep):
    """Move the kept entries of each row to its front; return the arrays and counts."""
    count = keep.sum(axis=1)
    rows = np.nonzero(keep)[0]
    columns = (np.cumsum(keep, axis=1) - 1)[keep]
    width = int(count.max())
    out = []
    for a in arrays:
        b = np.zeros((keep.shape[0], width), dtype=a.dtype)
        b[rows, columns] = a[keep]
        out.append(b)
    return out, count


def _not_convex(ax, ay, count):
    """Entries that are no strict left turn between their row neighbours."""
    px, py = _shift(ax, count, -1), _shift(ay, count, -1)
    qx, qy = _shift(ax, count, 1), _shift(ay, count, 1)
    turn = (ax - px) * (qy - ay) - (ay - py) * (qx - ax)
    valid = np.arange(ax.shape[1]) < count[:, None]
    return valid & (turn <= 0), valid


def _convex_hull(ax, ay, label, count):
    """Convex hull, row by row, of 2-D points sorted by angle around the origin.

    The origin must lie strictly inside every row's hull. A point that makes
    no strict left turn between its two neighbours lies in the triangle they
    span with the origin, so it is not a hull vertex; all such points are
    removed at once, and passes repeat (on the rows that changed) until
    every row is convex. Only the first ``count[r]`` entries of row ``r`` are
    points. Returns the compacted arrays and the vertex counts.
    """
    drop, valid = _not_convex(ax, ay, count)
    (ax, ay, label), count = _compact((ax, ay, label), valid & ~drop)
    active = np.arange(ax.shape[0])
    while active.size:
        drop, valid = _not_convex(ax[active], ay[active], count[active])
        changed = drop.any(axis=1)
        active = active[changed]
        if not active.size:
            break
        keep = (valid & ~drop)[changed]
        (sx, sy, sl), sc = _compact((ax[active], ay[active], label[active]), keep)
        width = sx.shape[1]
        ax[active, :width], ay[active, :width], label[active, :width] = sx, sy, sl
        count[active] = sc
    width = int(count.max())
    return ax[:, :width], ay[:, :width], label[:, :width], count


def _local_voronoi(x, y, neighbors):
    """Voronoi cell of the origin among the projected neighbours, row by row.

    The cell is the intersection of the half-planes ``{z : 2 q . z <= |q|^2}``
    over the neighbours ``q = (x, y)``, written ``{z : a . z <= 1}`` with the
    polar-dual point ``a = 2 q / |q|^2``; its edges belong to the vertices of
    the convex hull of the dual points. Four half-planes at the neighbourhood
    radius bound the cell of a point on the boundary of the cloud.

    Returns the cell areas (n_points,) and, for every cell edge shared with a
    neighbour, the triplets ``(row, neighbour, weight)`` with weight
    ``edge length / distance``.
    """
    n_points = x.shape[0]
    squared = x * x + y * y
    radius2 = squared.max(axis=1, keepdims=True)
    usable = squared > (_MIN_PROJECTED**2) * radius2
    scale = np.where(usable, 2.0 / np.where(usable, squared, 1.0), 0.0)
    bound = 1.0 / np.sqrt(radius2)
    zero = np.zeros_like(bound)
    ax = np.concatenate([scale * x, bound, zero, -bound, zero], axis=1)
    ay = np.concatenate([scale * y, zero, bound, zero, -bound], axis=1)
    label = np.concatenate([np.where(usable, neighbors, -1), np.full((n_points, 4), -1)], axis=1)
    # Sort by angle, ties by distance from the origin, so equal points are adjacent.
    order = np.lexsort((ax * ax + ay * ay, np.arctan2(ay, ax)), axis=1)
    ax, ay, label = (np.take_along_axis(a, order, axis=1) for a in (ax, ay, label))
    # Equal dual points (two neighbours with one projection) would both fail
    # the strict turn test: keep only the first of each run.
    same = np.zeros(ax.shape, dtype=bool)
    same[:, 1:] = (ax[:, 1:] == ax[:, :-1]) & (ay[:, 1:] == ay[:, :-1])
    count = np.full(n_points, ax.shape[1])
    if same.any():
        (ax, ay, label), count = _compact((ax, ay, label), ~same)
    ax, ay, label, count = _convex_hull(ax, ay, label, count)

    # Vertex k of the cell is where the lines of hull points k and k + 1 meet.
    valid = np.arange(ax.shape[1]) < count[:, None]
    bx, by = _shift(ax, count, 1), _shift(ay, count, 1)
    det = np.where(valid, ax * by - ay * bx, 1.0)
    vx = np.where(valid, (by - ay) / det, 0.0)
    vy = np.where(valid, (ax - bx) / det, 0.0)
    ux, uy = _shift(vx, count, -1), _shift(vy, count, -1)
    area = 0.5 * np.sum(np.where(valid, ux * vy - uy * vx, 0.0), axis=1)
    shared = valid & (label >= 0)
    # Edge of hull point k runs from vertex k - 1 to vertex k; |a| = 2 / distance.
    weight = np.hypot(vx - ux, vy - uy)[shared] * np.hypot(ax, ay)[shared] * 0.5
    rows = np.nonzero(shared)[0]
    return area, rows, label[shared], weight


def knn_laplacian(points, *, n_neighbors=30, n_jobs=None):
    """A Laplacian for a point cloud sampled from a surface.

    Each point gets the Voronoi cell of its neighbourhood in an estimated
    tangent plane; the cell area is its mass and the cell edges give the
    weights, which are the cotangent weights of the local Delaunay
    triangulation. The result approximates the Laplace-Beltrami operator of
    the sampled surface with the conventions of :func:`cotangent_laplacian`.

    Parameters
    ----------
    points : array-like of shape (n_points, 3) or open3d PointCloud
        Point positions, or an ``open3d.geometry.PointCloud`` (or
        ``open3d.t.geometry.PointCloud``). open3d is never imported.
    n_neighbors : int, default=30
        Number of nearest neighbours per point, at least 3 and less than
        ``n_points``. They estimate the tangent plane and must surround the
        point's Voronoi cell: about 6 neighbours form the cell on average,
        and fewer than about 20 neighbours miss some.
    n_jobs : int, default=None
        Threads for the nearest-neighbour query (scipy's ``cKDTree``
        ``workers``). ``None`` means 1 and ``-1`` all cores.

    Returns
    -------
    laplacian : Laplacian
        ``Laplacian(W, mass)`` with one vertex per point.

    Raises
    ------
    TypeError
        If ``points`` is not numeric or ``n_neighbors`` or ``n_jobs`` is not
        an integer.
    ValueError
        If ``points`` has the wrong shape, is not finite, holds two points at
        the same position, or has no more than ``n_neighbors`` points.

    See Also
    --------
    cotangent_laplacian : The operator of a triangle mesh.
    Laplacian : The (stiffness, mass) pair.

    Notes
    -----
    For each point ``p_i``, with its ``n_neighbors`` nearest neighbours
    (Euclidean, from a KD-tree):

    1. The tangent plane is spanned by the two leading principal axes of the
       neighbourhood, and the neighbours are projected to it, giving planar
       offsets ``q_j`` from ``p_i``.
    2. The cell of ``p_i`` is its Voronoi cell among the ``q_j``, the
       intersection of the half-planes ``2 q_j . z <= |q_j|^2``. It is found
       for all points at once: the polar-dual points ``2 q_j / |q_j|^2`` are
       sorted by angle and the points that are no hull vertex are removed in
       vectorized passes; the hull vertices are the half-planes that bound
       the cell. Four more half-planes at the distance of the farthest
       neighbour bound the cell of a point on the boundary of the cloud.
    3. The mass of ``p_i`` is the cell's area, and
       ``w_ij = (length of the cell edge shared with q_j) / |q_j|``, which
       is ``(cot(alpha) + cot(beta)) / 2`` of the Delaunay triangulation of
       the neighbourhood.

    The stiffness is ``W[i, j] = -(w_ij + w_ji) / 2`` off the diagonal and
    the negated row sum on it (``w_ij`` is zero where ``q_j`` does not bound
    the cell of ``p_i``), so ``W`` is symmetric, has zero row sums and
    nonpositive off-diagonal entries, and is positive semidefinite. The
    masses of a closed surface sum to its area up to the sampling error. On
    uniform random points of the unit sphere the first 24 nonzero
    eigenvalues of ``W v = lambda diag(mass) v`` are within 0.2% (8000
    points) and 0.05% (32000 points) of ``l (l + 1)``, mean relative error.

    Degenerate clouds give a finite operator: a planar cloud is an open
    surface whose boundary cells are bounded as above (their areas overestimate
    the true ones by up to the neighbourhood radius); a collinear cloud gives
    strip-shaped cells of that width. A neighbour whose projection falls on
    the point itself (across a thin sheet) is ignored. Two points at one
    position raise a ``ValueError``: merge them first.

    References
    ----------
    .. [1] G. Voronoi, "Nouvelles applications des parametres continus a la
       theorie des formes quadratiques", J. reine angew. Math. 134, 1908.
    .. [2] U. Pinkall and K. Polthier, "Computing discrete minimal surfaces
       and their conjugates", Experimental Mathematics 2(1), 1993.
    .. [3] N. Sharp and K. Crane, "A Laplacian for nonmanifold triangle
       meshes", Computer Graphics Forum 39(5), 2020 (local Delaunay
       triangulations of point neighbourhoods).

    Examples
    --------
    A regular planar grid: each interior cell is the unit square, so the
    interior weights are 1 to the four axis neighbours and 0 to the diagonal
    ones.

    >>> import numpy as np
    >>> from skrpca import knn_laplacian
    >>> g = np.arange(5.0)
    >>> P = np.array([[x, y, 0.0] for x in g for y in g])
    >>> lap = knn_laplacian(P, n_neighbors=8)
    >>> center = 12  # the point (2, 2)
    >>> float(lap.mass[center])
    1.0
    >>> row = lap.stiffness[center].toarray().ravel()
    >>> {int(j): float(row[j]) for j in np.flatnonzero(row)}
    {7: -1.0, 11: -1.0, 12: 4.0, 13: -1.0, 17: -1.0}
    """
    P = check_points(_points_of(points))
    n_points = P.shape[0]
    n_neighbors = check_int(n_neighbors, "n_neighbors", minimum=3)
    if n_jobs is not None:
        n_jobs = check_int(n_jobs, "n_jobs")
        if n_jobs == 0:
            raise ValueError("n_jobs must be a nonzero integer or None, got 0.")
    if n_points <= n_neighbors:
        raise ValueError(
            f"points must hold more than n_neighbors={n_neighbors} points, got {n_points}."
        )

    tree = cKDTree(P)
    distances, neighbors = tree.query(P, n_neighbors + 1, workers=1 if n_jobs is None else n_jobs)
    if np.any(distances[:, 1] == 0):
        i = int(np.flatnonzero(distances[:, 1] == 0)[0])
        j = int(neighbors[i, 1] if neighbors[i, 1] != i else neighbors[i, 0])
        raise ValueError(
            f"points {min(i, j)} and {max(i, j)} are at the same position; a point cloud "
            "Laplacian needs distinct points. Merge duplicates first, e.g. "
            "np.unique(points, axis=0)."
        )
    # Column 0 is the point itself (distance 0, and no other point is at 0).
    neighbors = neighbors[:, 1:]

    mass = np.empty(n_points)
    rows, cols, weights = [], [], []
    for start in range(0, n_points, _BLOCK):
        block = neighbors[start : start + _BLOCK]
        x, y = _tangent_coordinates(P, P[start : start + _BLOCK], block)
        area, r, c, w = _local_voronoi(x, y, block)
        mass[start : start + _BLOCK] = area
        rows.append(r + start)
        cols.append(c)
        weights.append(w)
    rows, cols, weights = (np.concatenate(a) for a in (rows, cols, weights))
    half = sp.csr_matrix((weights, (rows, cols)), shape=(n_points, n_points))
    off_diagonal = (half + half.T) * 0.5
    stiffness = sp.diags(np.asarray(off_diagonal.sum(axis=1)).ravel()) - off_diagonal
    return Laplacian(stiffness.tocsr(), mass)
