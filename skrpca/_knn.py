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

# Two dual points whose directions from the origin differ by less than this
# angle (radians) are on one ray: of neighbours in one direction only the
# nearest bounds the cell. Rounding puts the duals of collinear neighbours
# (a grid row) about 1e-16 apart; distinct directions this close are so rare
# that merging them changes nothing measurable.
_SAME_RAY = 1e-8

# A dual point whose turn between its row neighbours is below this fraction
# of both the product of the two edge lengths (the sine of the turn) and of
# the chord length times its norm (its distance beyond the chord) lies on the
# chord up to rounding: its cell edge has length zero, and it is removed.
_FLAT_TURN = 1e-12

# Consecutive cell half-planes are at least _SAME_RAY apart in direction, so
# the sine of the angle between them is never below this.
_MIN_SINE = 1e-12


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
    and its neighbours); coordinates are taken relative to the point. Each
    neighbourhood is scaled by a power of two (exactly) to a largest offset
    coordinate in [0.5, 1), so that no square of an offset under- or
    overflows. Returns ``x, y`` of shape (n_centers, n_neighbors) in these
    units and the exponents ``e`` (n_centers,): true lengths are ``2**e``
    times as large.
    """
    offsets = P[neighbors] - centers[:, None, :]
    _, exponent = np.frexp(np.abs(offsets).max(axis=(1, 2)))
    offsets = np.ldexp(offsets, -exponent[:, None, None])
    centered = offsets - offsets.sum(axis=1, keepdims=True) / (neighbors.shape[1] + 1)
    covariance = np.matmul(centered.transpose(0, 2, 1), centered)
    _, axes = np.linalg.eigh(covariance)  # ascending eigenvalues
    planar = np.matmul(offsets, axes[:, :, [2, 1]])
    return planar[:, :, 0], planar[:, :, 1], exponent


def _shift(a, count, step):
    """``a[:, (j + step) % count]`` for the first ``count[r]`` entries of each row.

    The entries past ``count[r]`` are copies of entries of ``a`` (never
    uninitialized memory), so arithmetic on them cannot overflow.
    """
    rows = np.arange(a.shape[0])
    b = np.empty_like(a)
    if step == 1:
        b[:, :-1] = a[:, 1:]
        b[:, -1] = a[:, -1]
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


def _prune(arrays, count, removable):
    """Remove entries from every row, pass after pass, until none is removable.

    ``arrays`` are (n_rows, width) arrays whose first two are the x and y of
    2-D points sorted by angle around the origin; only the first ``count[r]``
    entries of row ``r`` are points. ``removable(ax, ay, count)`` returns the
    entries to remove and the valid ones; each pass removes them all at once
    and compacts the rows, and later passes only look at the rows that
    changed. Returns the arrays, trimmed to the widest row, and the counts.
    """
    arrays, count = list(arrays), count.copy()
    drop, valid = removable(arrays[0], arrays[1], count)
    active = np.flatnonzero(drop.any(axis=1))
    if active.size:
        arrays, count = _compact(arrays, valid & ~drop)
    while active.size:
        sub = [a[active] for a in arrays]
        drop, valid = removable(sub[0], sub[1], count[active])
        changed = drop.any(axis=1)
        active = active[changed]
        if not active.size:
            break
        sub, sub_count = _compact([s[changed] for s in sub], (valid & ~drop)[changed])
        width = sub[0].shape[1]
        for a, s in zip(arrays, sub):
            a[active, :width] = s
        count[active] = sub_count
    width = int(count.max())
    return [a[:, :width] for a in arrays], count


def _same_ray(ax, ay, count):
    """Entries on one ray from the origin with a row neighbour and not the farthest.

    Of a run of consecutive points within ``_SAME_RAY`` of one direction the
    farthest (the nearest neighbour, whose half-plane implies the others) is
    kept, and of equal ones the first.
    """
    norm2 = ax * ax + ay * ay
    nx, ny, next_norm2 = (_shift(a, count, 1) for a in (ax, ay, norm2))
    cross = ax * ny - ay * nx
    valid = np.arange(ax.shape[1]) < count[:, None]
    same = valid & (ax * nx + ay * ny > 0) & (cross * cross <= _SAME_RAY**2 * norm2 * next_norm2)
    same_as_previous = _shift(same, count, -1)
    previous_norm2 = _shift(norm2, count, -1)
    drop = (same & (norm2 < next_norm2)) | (same_as_previous & (norm2 <= previous_norm2))
    return valid & drop, valid


def _not_convex(ax, ay, count):
    """Entries that make no left turn between their row neighbours, up to rounding.

    The turn counts as none if it is not positive, or if it is below
    ``_FLAT_TURN`` times both the product of the two edge lengths and the
    chord length times the point's norm (so the point lies on the chord).
    """
    px, py = _shift(ax, count, -1), _shift(ay, count, -1)
    qx, qy = _shift(ax, count, 1), _shift(ay, count, 1)
    ux, uy, vx, vy = ax - px, ay - py, qx - ax, qy - ay
    turn = ux * vy - uy * vx
    wx, wy = qx - px, qy - py
    scale2 = np.minimum(
        (ux * ux + uy * uy) * (vx * vx + vy * vy), (wx * wx + wy * wy) * (ax * ax + ay * ay)
    )
    valid = np.arange(ax.shape[1]) < count[:, None]
    flat = (turn <= 0) | (turn * turn <= _FLAT_TURN**2 * scale2)
    return valid & flat, valid


def _cell_error(i, problem):
    return ValueError(
        f"cannot build the tangent-plane Voronoi cell of point {i}: {problem}. A point cloud "
        "Laplacian needs a neighbourhood that spans a plane around each point."
    )


def _local_voronoi(x, y, neighbors, first=0):
    """Voronoi cell of the origin among the projected neighbours, row by row.

    The cell is the intersection of the half-planes ``{z : 2 q . z <= |q|^2}``
    over the neighbours ``q = (x, y)``, written ``{z : a . z <= 1}`` with the
    polar-dual point ``a = 2 q / |q|^2``; its edges belong to the vertices of
    the convex hull of the dual points. Four half-planes at the neighbourhood
    radius bound the cell of a point on the boundary of the cloud. Of dual
    points on one ray only the farthest is kept, and hull points on a chord
    (zero-length edges) are removed, so consecutive cell half-planes are never
    parallel. ``first`` is the index of row 0 in messages.

    Returns the cell areas (n_points,) and, for every cell edge shared with a
    neighbour, the triplets ``(row, neighbour, weight)`` with weight
    ``edge length / distance``.
    """
    n_points, n_neighbors = x.shape
    squared = x * x + y * y
    radius2 = squared.max(axis=1, keepdims=True)
    usable = squared > (_MIN_PROJECTED**2) * radius2
    if not np.all(usable.any(axis=1)):
        i = first + int(np.flatnonzero(~usable.any(axis=1))[0])
        raise _cell_error(
            i, f"all its {n_neighbors} neighbours project onto it in the estimated tangent plane"
        )
    scale = np.where(usable, 2.0 / np.where(usable, squared, 1.0), 0.0)
    bound = 1.0 / np.sqrt(radius2)
    zero = np.zeros_like(bound)
    ax = np.concatenate([scale * x, bound, zero, -bound, zero], axis=1)
    ay = np.concatenate([scale * y, zero, bound, zero, -bound], axis=1)
    label = np.concatenate([neighbors, np.full((n_points, 4), -1)], axis=1)
    kept = np.concatenate([usable, np.ones((n_points, 4), dtype=bool)], axis=1)
    # Sort by angle (ignored neighbours last), ties by distance from the origin.
    angle = np.where(kept, np.arctan2(ay, ax), 4.0)
    order = np.lexsort((ax * ax + ay * ay, angle), axis=1)
    ax, ay, label = (np.take_along_axis(a, order, axis=1) for a in (ax, ay, label))
    count = kept.sum(axis=1)
    (ax, ay, label), count = _prune((ax, ay, label), count, _same_ray)
    (ax, ay, label), count = _prune((ax, ay, label), count, _not_convex)

    # Vertex k of the cell is where the lines of hull points k and k + 1 meet.
    valid = np.arange(ax.shape[1]) < count[:, None]
    bx, by = _shift(ax, count, 1), _shift(ay, count, 1)
    det = ax * by - ay * bx
    sine2 = _MIN_SINE**2 * (ax * ax + ay * ay) * (bx * bx + by * by)
    degenerate = valid & ~((det > 0) & (det * det > sine2))
    if degenerate.any():
        i = first + int(np.flatnonzero(degenerate.any(axis=1))[0])
        raise _cell_error(i, "two consecutive half-planes of its cell are parallel")
    det = np.where(valid, det, 1.0)
    vx = np.where(valid, (by - ay) / det, 0.0)
    vy = np.where(valid, (ax - bx) / det, 0.0)
    ux, uy = _shift(vx, count, -1), _shift(vy, count, -1)
    area = 0.5 * np.sum(np.where(valid, ux * vy - uy * vx, 0.0), axis=1)
    shared = valid & (label >= 0)
    # Edge of hull point k runs from vertex k - 1 to vertex k; |a| = 2 / distance.
    weight = np.hypot(vx - ux, vy - uy)[shared] * np.hypot(ax, ay)[shared] * 0.5
    rows = np.nonzero(shared)[0]
    bad = ~(np.isfinite(area) & (area > 0))
    if bad.any() or not np.all(np.isfinite(weight)):
        i = first + int(np.flatnonzero(bad)[0] if bad.any() else rows[~np.isfinite(weight)][0])
        raise _cell_error(i, "its area or an edge length is not a finite positive number")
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
        the same position (or too close to tell apart), or has no more than
        ``n_neighbors`` points; or if a cell area is too small or too large
        for double precision (rescale the points).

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
    the point itself (across a thin sheet) is ignored. Of neighbours in one
    direction from the point (collinear ones, as on a grid) only the nearest
    bounds the cell, and a half-plane that only touches a cell vertex gets no
    edge, so a regular grid gives its Delaunay cotangent Laplacian to
    rounding: weight 1 to the four axis neighbours of a square grid and none
    to the diagonal ones. Lengths are rescaled by powers of two internally, so
    the result does not depend on the units as long as the cell areas are
    normal doubles (otherwise a ``ValueError`` asks to rescale). Two points at
    one position raise a ``ValueError``: merge them first.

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

    # Scale by a power of two (exactly) so that no coordinate difference and no
    # squared distance overflows, whatever the units.
    _, exponent = np.frexp(np.abs(P).max())
    P = np.ldexp(P, -exponent)

    tree = cKDTree(P)
    distances, neighbors = tree.query(P, n_neighbors + 1, workers=1 if n_jobs is None else n_jobs)
    if np.any(distances[:, 1] == 0):
        i = int(np.flatnonzero(distances[:, 1] == 0)[0])
        j = int(neighbors[i, 1] if neighbors[i, 1] != i else neighbors[i, 0])
        i, j = min(i, j), max(i, j)
        if np.array_equal(P[i], P[j]):
            raise ValueError(
                f"points {i} and {j} are at the same position; a point cloud Laplacian needs "
                "distinct points. Merge duplicates first, e.g. np.unique(points, axis=0)."
            )
        raise ValueError(
            f"points {i} and {j} are too close together to tell apart at the scale of the "
            "cloud (their distance underflows in double precision); merge them first."
        )
    # Column 0 is the point itself (distance 0, and no other point is at 0).
    neighbors = neighbors[:, 1:]

    mass = np.empty(n_points)
    rows, cols, weights = [], [], []
    for start in range(0, n_points, _BLOCK):
        block = neighbors[start : start + _BLOCK]
        x, y, scale = _tangent_coordinates(P, P[start : start + _BLOCK], block)
        area, r, c, w = _local_voronoi(x, y, block, first=start)
        with np.errstate(over="ignore"):
            mass[start : start + _BLOCK] = np.ldexp(area, 2 * (scale + exponent))
        rows.append(r + start)
        cols.append(c)
        weights.append(w)
    bad = ~((mass >= np.finfo(np.float64).tiny) & (mass <= np.finfo(np.float64).max))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"the cell area of point {i} ({mass[i]:.3g}) is outside the range of double "
            "precision: the points are too closely spaced or too far apart. Rescale them "
            "first, e.g. points / np.abs(points).max()."
        )
    rows, cols, weights = (np.concatenate(a) for a in (rows, cols, weights))
    half = sp.csr_matrix((weights, (rows, cols)), shape=(n_points, n_points))
    off_diagonal = (half + half.T) * 0.5
    stiffness = sp.diags(np.asarray(off_diagonal.sum(axis=1)).ravel()) - off_diagonal
    return Laplacian(stiffness.tocsr(), mass)
