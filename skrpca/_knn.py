"""A Laplacian for point clouds: local Voronoi cells in estimated tangent planes."""

import os
import warnings

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ._laplacian import Laplacian
from ._planar_cells import _local_voronoi
from ._tangent_planes import (
    _BLOCK,
    _GAP_NEIGHBOR,
    _frame_coordinates,
    _height_fits,
    _largest_gap,
    _lift,
    _off_surface,
    _on_fit,
    _tangent_coordinates,
    _tangent_frames,
    _turn_to_fits,
)
from ._validation import check_int, check_point_poses

__all__ = ["knn_laplacian"]

# A cell clipped by the hull of its neighbourhood is built again from this
# many times as many neighbours: a cell in a sparse part of a closed surface
# then gets the neighbours that bound it, and a cell on the boundary of an
# open cloud a hull closer to the cloud's own.
_GROWTH = 4

# A disc that a regrown cell's local triangulation leaves empty spans a hole
# where the sites within this many times its radius of its centre leave no angle
# around it wider than _SURROUNDED; on the outside of an open cloud's boundary
# they lie on one side of it.
_AROUND = 1.25
_SURROUNDED = np.pi / 2
# A site closer to the disc's centre than this times its radius lies inside it.
_EMPTY = 1 - 1e-6

# Points closer together than this fraction of the distance to their
# n_neighbors-th neighbour, or of the median of that distance over the cloud (for a
# cluster of more near-duplicates than n_neighbors, whose own neighbours are all in
# it), are merged into one site (as exact duplicates are).
_MERGE = 1e-6
_MERGE_ROUNDS = 3

# Of several poses, a neighbour whose distance in one pose exceeds this many
# times its distance in another is not a neighbour on the surface.
_STRETCH = 2.0

# A neighbour at least _APART times as far as the one before it in distance order,
# and as the site's _GAP_NEIGHBOR-th, begins another part: it and those after it are
# not joined.
_APART = 3.0

# A site farther from its _ISOLATED_RANK-th nearest neighbour than _ISOLATED times
# the median of that distance over those neighbours (or than _ISOLATED *
# _ISOLATED_CLOUD times its median over the cloud: stray points far out may be one
# another's nearest), and off the plane of the surface there (of the neighbour
# among them of the smallest such distance, with that one's nearest) by more than
# its distance along it, is isolated from the cloud: a stray point of a scan, to
# which no cell of the surface belongs. On random uniform points of a sphere or a
# square the ratio stays below 2.3, on the shipped horses' vertices and their
# random subsets below 4.1; a part sampled 10 times more sparsely beside a dense
# one reaches about 5 (its points lie in the plane of their neighbours besides).
_ISOLATED = 8.0
_ISOLATED_RANK = 6
_ISOLATED_CLOUD = 4.0
_ISOLATED_PLANE = 10

# The test of a neighbour from its own side (see _ignored) is made unless it
# would leave fewer than this many neighbours: a point whose own plane is
# wrong marks few of the other side's points itself, and the planes of those
# points are what keep it from them.
_MIN_KEPT_BOTH_WAYS = 3


def _points_of(points):
    """The positions of ``points``: read from a mesh or point-cloud file, or from an
    open3d, trimesh, meshio or pyvista object (none of them imported)."""
    if isinstance(points, (str, os.PathLike)):
        from ._shapes import read_mesh

        return read_mesh(points).vertices
    module = (type(points).__module__ or "").split(".")[0]
    if module == "open3d":
        if hasattr(points, "points"):  # open3d.geometry.PointCloud
            return np.asarray(points.points)
        # open3d.t.geometry.PointCloud and TriangleMesh: their positions, if any (an
        # empty one has none, which the checks then name).
        for attribute in ("point", "vertex"):
            if hasattr(points, attribute):
                fields = getattr(points, attribute)
                return (fields.positions.numpy() if "positions" in fields
                        else np.zeros((0, 3)))
        if hasattr(points, "vertices"):  # open3d.geometry.TriangleMesh
            return np.asarray(points.vertices)
    if module == "trimesh" and hasattr(points, "vertices"):  # Trimesh, PointCloud
        return np.asarray(points.vertices)
    if module in ("meshio", "pyvista") and hasattr(points, "points"):
        return np.asarray(points.points)
    return points


def knn_laplacian(points, *, n_neighbors=30, n_jobs=None):
    """A Laplacian for a point cloud sampled from a surface.

    Each point gets the Voronoi cell of its neighbourhood in an estimated
    tangent plane; the cell area is its mass and the cell edges give the
    weights, which are the cotangent weights of the local Delaunay
    triangulation. The result approximates the Laplace-Beltrami operator of
    the sampled surface with the conventions of :func:`cotangent_laplacian`.

    Parameters
    ----------
    points : array-like of shape (n_points, 3) or (n_poses, n_points, 3), path or point cloud
        Point positions (``(n_points, 2)``: planar, ``z = 0``); a file that
        :func:`read_mesh` reads (its vertices; faces are not used); an
        ``open3d.geometry.PointCloud`` or ``open3d.t.geometry.PointCloud``,
        or the vertices of an open3d ``TriangleMesh``, a
        ``trimesh.Trimesh`` or ``trimesh.PointCloud``, a ``meshio.Mesh`` or a
        ``pyvista`` data set (none of these libraries is imported); or
        several poses of the same points: point ``i`` is the same point of
        the surface in every pose. Several poses tell the points that are
        neighbours on the surface from those that are merely close in one
        pose (legs that touch, lips that close); see the Notes.
    n_neighbors : int, default=30
        Number of nearest neighbours per point, at least 3. They must
        surround the point's Voronoi cell (the nearest 10 of them give the
        tangent plane): about 6 neighbours form the cell on average, and
        fewer than about 20 neighbours miss some. A cloud of no more than ``n_neighbors``
        distinct points uses all of them, with a warning.
    n_jobs : int, default=None
        Threads for the nearest-neighbour query (scipy's ``cKDTree``
        ``workers``), at most one per core. ``None`` means 1, ``-1`` all
        cores and ``-2`` all but one, as in joblib.

    Returns
    -------
    laplacian : Laplacian
        ``Laplacian(W, mass)`` with one vertex per point.

    Raises
    ------
    TypeError
        If ``points`` is not numeric or ``n_neighbors`` or ``n_jobs`` is not
        an integer.
    FileNotFoundError
        If ``points`` is a path to no file.
    ValueError
        If ``points`` has the wrong shape (or its poses different numbers of
        points), no pose, is not finite or holds fewer than 3 distinct
        points; or if a cell area is too small or too large for double
        precision (rescale the points).

    Warns
    -----
    UserWarning
        If points coincide (or nearly: closer than ``1e-6`` times the
        distance to their ``n_neighbors``-th neighbour, or than ``1e-6`` times
        the cloud's median of it) and are merged, or if
        the cloud has no more than ``n_neighbors`` distinct points, or if
        some points stand off the cloud (stray points of a scan; see the
        Notes).

    See Also
    --------
    cotangent_laplacian : The operator of a triangle mesh.
    Laplacian : The (stiffness, mass) pair.

    Notes
    -----
    For each point ``p_i``, with its ``n_neighbors`` nearest neighbours
    (Euclidean, from a KD-tree):

    1. The tangent plane is spanned by the two leading principal axes of the
       nearest 10 neighbours (the point's ring and a few more: a wider
       neighbourhood reaches where the surface has turned away from the
       plane, around a leg or an ear), or of all ``n_neighbors`` where
       their plane is more than 45 degrees from that of the nearest 10
       (which then lie along a curve, as one ring of a tube sampled in rings
       far apart), unless these lie flat around the point on a sheet that
       the neighbourhood reaches past on one side only, farther than the 6th
       neighbour: a plate two or three spacings thick, whose other face
       tilts the plane of all. The neighbours are projected to it, giving planar
       offsets ``q_j`` from ``p_i``. A neighbour that rises above the plane
       by more than its distance in the plane (45 degrees), or above whose
       own plane ``p_i`` rises so, is ignored: it lies across a thin gap
       (the other leg, the other lip) or around a thin part (the far side of
       a tail), not on the sheet of the surface through ``p_i``; so is a
       neighbour past the first gap in height above or below the plane
       wider than 0.4 times the distance of the 6th neighbour (the other side
       of a thin part). Where this would leave fewer than 6 neighbours (the
       tip of a thin part), only the tests in the plane of ``p_i`` apply,
       or none. Where the nearest 10 are thick against their width (half of
       them on the other side of a part about one spacing thin, which tilts
       their plane so that the other side is neither steep nor past a
       gap), the plane is fitted again through ``p_i``, to its nearest 20
       neighbours weighted by their closeness to it; it is taken if it
       puts neighbours past a gap in height on a sheet parallel to it. A
       neighbour is also ignored if ``p_i`` is past the gap in height over
       the neighbour's own plane, so that no cell of either side bounds
       the other's.
    2. The cell of ``p_i`` is its Voronoi cell among the ``q_j``, the
       intersection of the half-planes ``2 q_j . z <= |q_j|^2``. It is found
       for all points at once: the polar-dual points ``2 q_j / |q_j|^2`` are
       sorted by angle and the points that are no hull vertex are removed in
       vectorized passes; the hull vertices are the half-planes that bound
       the cell. The cell is clipped to the convex hull of the point and its
       neighbours, which changes only the cells on or near the boundary of
       an open cloud; such a cell is built again from ``4 * n_neighbors``
       neighbours, which bound it where a closed surface is sparse. Where
       these lie on one side of ``p_i`` (a boundary, where the plane of the
       nearest tilts towards the inside of a curved surface: on the rim of a
       tube, by 8.6 degrees at 30 points around), the plane is first turned to
       that of the height function of step 4, if that function, fitted again
       over the new plane, is level at ``p_i`` to within 2 degrees. If the cell
       then reaches past its 8th neighbour, into a hole that the larger hull
       spans, it is clipped to the hull of its nearest ``n_neighbors``,
       unless a neighbour that bounds it there is twice as far from its own
       6th neighbour as the point is from its own, and the cell reaches no
       farther than twice that: a change of sampling density, not a hole.
       Last, where two neighbours that bound the cell in turn, less than a
       half turn apart, form with ``p_i`` a triangle whose circumcircle is
       more than twice the largest 6th-neighbour distance of the three in
       radius, holds no point and is surrounded by the cloud near the plane,
       the triangle spans a hole, and the cell is cut along the line through
       their midpoints.
    3. The mass of ``p_i`` is the cell's area, and
       ``w_ij = (length of the cell edge shared with q_j) / |q_j|``, which
       is ``(cot(alpha) + cot(beta)) / 2`` of the Delaunay triangulation of
       the neighbourhood.
    4. Both are lifted from the plane to the surface: a quadratic height
       function over the plane is fitted to ``p_i`` and its nearest 20
       neighbours on its sheet, and the mass and weights of ``p_i`` are
       multiplied by the ratio (at most 1.2) of the areas on that surface
       and in the plane of the fan of triangles from ``p_i`` towards the
       neighbours that bound its cell (to 0.74 of the way). Lifting both
       keeps the eigenvalues of functions along a thin part, whose energy
       and mass the projection shrinks alike. Each weight ``w_ij`` is then
       multiplied by ``1 - (r / d)**2`` (none below 0), ``r`` the height of
       the neighbour off the height function of ``p_i`` and ``d`` the
       larger of its distance and that of the 6th neighbour: a neighbour
       across a contact or a thin part that the tests of step 1 kept
       stands off the fitted surface by about the gap, where a neighbour
       on a smooth sheet lies on it up to the fit's error.

    The stiffness is ``W[i, j] = -(w_ij + w_ji) / 2`` off the diagonal and
    the negated row sum on it (``w_ij`` is zero where ``q_j`` does not bound
    the cell of ``p_i``), so ``W`` is symmetric, has zero row sums and
    nonpositive off-diagonal entries, and is positive semidefinite. The
    masses of a closed surface sum to its area up to the sampling error. On
    uniform random points of the unit sphere the first 24 nonzero
    eigenvalues of ``W v = lambda diag(mass) v`` are within 0.2% (8000
    points) and 0.05% (32000 points) of ``l (l + 1)``, mean relative error.

    An open cloud gets free (Neumann) boundary conditions, and its masses sum
    to the area of the region the points span, as a mesh through them would:
    an ``8 x 8`` grid of unit spacing has area ``7 x 7 = 49``, its corner
    cells ``0.5 x 0.5``. On uniform random points of the unit square the
    masses sum to 0.989 (2000 points) and 0.993 (8000 points), and the first
    15 nonzero Neumann eigenvalues ``pi**2 (i**2 + j**2)`` are within 1.0%
    and 0.8%, mean relative error. A part of a closed surface thinner than
    the neighbourhood is flattened by the projection to the tangent plane;
    step 4 gives its area back: on a torus of tube radius 0.1 (ring radius
    2) sampled by 6000 random points, about 17 around the tube, the masses
    sum to 0.992 of the area (0.960 in the tangent planes).

    Several poses, ``(n_poses, n_points, 3)``, are taken to be near-isometric
    (the surface bends but does not stretch much, as an animal's skin from
    pose to pose), with the same points in the same order. The distance of
    two points is then the largest of their distances over the poses: points
    near on the surface stay near in every pose, while points that are only
    close in one pose (parts that touch) are far in another, so the
    neighbours are the ``n_neighbors`` nearest in this distance (found
    exactly). Where the poses disagree about a neighbour, its distance in
    one pose more than twice that in another, it is not a neighbour on the
    surface and is ignored as in step 1. The cells are built in every pose
    from these neighbours and their masses and weights averaged over the
    poses (for poses that differ by rigid motions this is the one-pose
    operator). A single pose, as a 2-D array or of shape ``(1, n_points,
    3)``, gives one operator.

    A stray point of a scan, off the sampled surface, has no cell of the
    surface: the cell it would get reaches out to the surface, hundreds of
    times a surface point's and weakly joined to it, which would add an
    eigenfunction of low frequency at it alone. A point whose 6th nearest
    neighbour is more than 8 times as far as those neighbours' own (or than
    32 times the cloud's median of it), and which stands off the plane of
    the surface there (of the one of those 6 whose own 6th is nearest) by more
    than its distance along it, is taken for one, with a warning. It is
    joined, with equal weights, to those of its 6 nearest neighbours that are
    not stray and lie near the nearest of them (so that a stray point between
    two pieces joins one), and gets their median mass and weight sum. On the
    unit sphere of 3000 points with 10 stray points 2 to 10 radii away, the
    first 8 nonzero eigenvalues are then within 1% of those without them
    (the lowest was 0.03, against 2).
    Random uniform samples, the shipped horses' vertices, their random
    subsets and a part sampled 10 times more sparsely than the rest have
    none; a part sampled 100 times more sparsely may have a few.

    Degenerate clouds give a finite operator: a collinear cloud gives
    strip-shaped cells as wide as the neighbourhood. A neighbour whose
    projection falls on the point itself (across a thin sheet) is ignored. Of neighbours in one
    direction from the point (collinear ones, as on a grid) only the nearest
    bounds the cell, and a half-plane that only touches a cell vertex gets no
    edge, so a regular grid gives its Delaunay cotangent Laplacian to
    rounding: weight 1 to the four axis neighbours of a square grid and none
    to the diagonal ones. Lengths are rescaled by powers of two internally, so
    the result does not depend on the units as long as the cell areas are
    normal doubles (otherwise a ``ValueError`` asks to rescale). Points at one
    position (or nearly) are merged into one site, with a warning: its cell
    is computed once, and each of its ``m`` points gets ``1 / m`` of the
    cell's area and is joined to the points of a neighbouring site with
    ``1 / m`` of the weight (shared out again among that site's points).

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

    Several poses of the same points: poses that differ by a rigid motion
    (here a quarter turn) give the operator of one pose.

    >>> turned = P @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    >>> both = knn_laplacian(np.stack([P, turned]), n_neighbors=8)
    >>> bool(np.allclose(both.mass, lap.mass)), bool(abs(both.stiffness - lap.stiffness).max() < 1e-12)
    (True, True)
    """
    poses = check_point_poses(_points_of(points))
    n_points = poses.shape[1]
    n_neighbors = check_int(n_neighbors, "n_neighbors", minimum=3)
    if n_jobs is not None:
        n_jobs = check_int(n_jobs, "n_jobs")
        if n_jobs == 0:
            raise ValueError("n_jobs must be a nonzero integer or None, got 0.")
    # As in joblib: -1 is every core, -2 all but one, and so on (at least one).
    cores = os.cpu_count() or 1
    workers = 1 if n_jobs is None else min(n_jobs if n_jobs > 0 else cores + 1 + n_jobs, cores)
    workers = max(workers, 1)

    # Scale by a power of two (exactly) so that no coordinate difference and no
    # squared distance overflows, whatever the units.
    _, exponent = np.frexp(np.abs(poses).max())
    poses = np.ldexp(poses, -exponent)

    site_of, sites, tree, neighbors = _sites(poses, n_neighbors, workers)
    n_sites = sites.size
    Q = poses[:, sites]
    if n_sites < n_points:
        warnings.warn(
            f"{n_points - n_sites} points coincide with another point (or lie closer to it "
            f"than {_MERGE:g} times their neighbourhood radius) and were merged with it: the "
            f"{n_points} points give {n_sites} sites. Points at one site share its cell: "
            "each gets an equal part of its area and of its weights.",
            UserWarning,
            stacklevel=2,
        )
    k = neighbors.shape[1]
    if k < n_neighbors:
        warnings.warn(
            f"n_neighbors={n_neighbors} but the cloud has only {n_sites} distinct points; "
            f"using n_neighbors={k}.",
            UserWarning,
            stacklevel=2,
        )

    mass, rows, cols, weights = _mean_cells(Q, neighbors, sites, tree, workers, exponent)
    # Stray points first: the cells they would get may leave the range of doubles.
    isolated, reach = _isolated(Q, neighbors)
    if isolated.any():
        mass, rows, cols, weights = _join_isolated(mass, rows, cols, weights, Q, neighbors,
                                                   isolated, reach)
        warnings.warn(
            f"{np.count_nonzero(isolated)} points (the first: point "
            f"{int(sites[np.flatnonzero(isolated)[0]])}) stand off the cloud: their "
            f"{_ISOLATED_RANK}th nearest neighbour is more than {_ISOLATED:g} times as far "
            "as their neighbours' own, and they lie off their neighbours' plane (stray "
            "points of a scan, off the sampled surface). Each was joined to the nearest "
            f"of its {_ISOLATED_RANK} nearest neighbours on the surface and given their "
            "median cell; remove them first (e.g. with "
            "open3d's remove_statistical_outlier) for an operator of the surface alone.",
            UserWarning,
            stacklevel=2,
        )
    bad = ~((mass >= np.finfo(np.float64).tiny) & (mass <= np.finfo(np.float64).max))
    if bad.any():
        i = int(sites[np.flatnonzero(bad)[0]])
        raise ValueError(
            f"the cell area of point {i} ({mass[bad][0]:.3g}) is outside the range of double "
            "precision: the points are too closely spaced or too far apart. Rescale them "
            "first, e.g. points / np.abs(points).max()."
        )
    half = sp.csr_matrix((weights, (rows, cols)), shape=(n_sites, n_sites))
    off_diagonal = (half + half.T) * 0.5
    if n_sites < n_points:
        # Site s is shared by its n_s points: each gets mass / n_s, and points
        # at sites s and t are joined with weight w_st / (n_s n_t).
        multiplicity = np.bincount(site_of, minlength=n_sites)
        share = sp.csr_matrix(
            (1.0 / multiplicity[site_of], (np.arange(n_points), site_of)),
            shape=(n_points, n_sites),
        )
        off_diagonal = (share @ off_diagonal @ share.T).tocsr()
        mass = (mass / multiplicity)[site_of]
    stiffness = sp.diags(np.asarray(off_diagonal.sum(axis=1)).ravel()) - off_diagonal
    return Laplacian(stiffness.tocsr(), mass)


def _sites(poses, n_neighbors, workers):
    """Merge coincident and nearly coincident points; query the sites' neighbours.

    Points are coincident when they are in every pose, and distances are the
    largest over the poses (see :func:`_nearest`). Returns the site of each
    point (n_points,), the index of the first point of each site (n_sites,),
    numbered in order of first appearance, the KD-tree of the sites in the
    first pose, and the neighbours of each site among the sites (n_sites,
    k), without the site itself, with ``k = min(n_neighbors, n_sites - 1)``.
    """
    n_poses, n_points = poses.shape[:2]
    together = poses.transpose(1, 0, 2).reshape(n_points, 3 * n_poses)
    _, first, site_of = np.unique(together, axis=0, return_index=True, return_inverse=True)
    site_of = site_of.ravel()
    for attempt in range(_MERGE_ROUNDS):
        # Renumber the sites in order of first appearance.
        order = np.argsort(first, kind="stable")
        relabel = np.empty(order.size, dtype=np.intp)
        relabel[order] = np.arange(order.size)
        sites, site_of = first[order], relabel[site_of]
        n_sites = sites.size
        if n_sites < 3:
            raise ValueError(
                f"points must hold at least 3 distinct points for a surface, got {n_sites} "
                f"(of {n_points} points)."
            )
        k = min(n_neighbors, n_sites - 1)
        Q = poses[:, sites]
        tree = cKDTree(Q[0])
        distances, neighbors = _nearest(Q, tree, np.arange(n_sites), k + 1, workers)
        reach = np.maximum(distances[:, -1:], np.median(distances[:, -1]))
        close = distances[:, 1:] <= _MERGE * reach
        if attempt == _MERGE_ROUNDS - 1 or not close.any():
            # Sites still this close after the last round (merging changes the
            # neighbourhoods) are kept apart: their cells are valid, if small.
            break
        pairs = np.nonzero(close)
        graph = sp.coo_matrix(
            (np.ones(pairs[0].size), (pairs[0], neighbors[:, 1:][pairs])),
            shape=(n_sites, n_sites),
        )
        _, group = connected_components(graph, directed=False)
        first = np.full(group.max() + 1, n_points)
        np.minimum.at(first, group, sites)
        site_of = group[site_of]
    # Column 0 is the site itself: no other site is at distance 0.
    return site_of, sites, tree, neighbors[:, 1:]


def _nearest(Q, tree, centers, k, workers):
    """The ``k`` nearest sites of ``centers`` in the largest distance over the poses.

    ``Q`` (n_poses, n_sites, 3) holds the sites in every pose and ``tree``
    those of the first pose. The distance of two sites is the largest of
    their distances in the poses, so sites that are near in one pose and far
    in another are far. The result is exact: a site within distance ``r`` in
    every pose is within ``r`` in the first, so the candidates, the nearest
    in the first pose, are enough once the farthest of them in the first
    pose is farther than the ``k``-th nearest found; rows for which it is not
    get twice as many, until it is. Sites at equal distances are ordered by
    their coordinates in the first pose, not by their indices, so that the
    order of the points changes nothing (a mesh's vertices have such ties).
    Returns the distances and the sites (n_centers, k), nearest first, the
    center itself in column 0.
    """
    n_poses, n_sites = Q.shape[:2]
    distances = np.empty((centers.size, k))
    neighbors = np.empty((centers.size, k), dtype=np.intp)
    todo = np.arange(centers.size)
    count = min(k + 1 if n_poses == 1 else 2 * k, n_sites)
    while todo.size:
        reach, candidates = tree.query(Q[0, centers[todo]], count, workers=workers)
        # The same arithmetic for one pose as for several (equal poses give one's).
        offsets = Q[:, candidates] - Q[:, centers[todo], np.newaxis]
        largest = np.sqrt(np.max(np.sum(offsets * offsets, axis=3), axis=0))
        order = _by_distance_then_position(largest, candidates, Q[0])[:, :k]
        distances[todo] = np.take_along_axis(largest, order, axis=1)
        neighbors[todo] = np.take_along_axis(candidates, order, axis=1)
        if count == n_sites:
            break
        todo = todo[reach[:, -1] <= distances[todo, -1]]
        count = min(2 * count, n_sites)
    return distances, neighbors


def _by_distance_then_position(distances, candidates, points):
    """The order of each row's candidates by distance, equal ones by their ``points``."""
    order = np.argsort(distances, axis=1, kind="stable")
    ordered = np.take_along_axis(distances, order, axis=1)
    tied = np.flatnonzero(np.any(ordered[:, 1:] == ordered[:, :-1], axis=1))
    if tied.size:
        position = points[np.take_along_axis(candidates[tied], order[tied], axis=1)]
        within = np.lexsort((position[..., 2], position[..., 1], position[..., 0],
                             ordered[tied]), axis=-1)
        order[tied] = np.take_along_axis(order[tied], within, axis=1)
    return order


def _stretched(Q, centers, neighbors):
    """Neighbours whose distance in one pose exceeds ``_STRETCH`` times that in another,
    and those past a jump in distance (see ``_APART``)."""
    out = np.empty(neighbors.shape, dtype=bool)
    for start in range(0, centers.size, _BLOCK):
        rows = slice(start, start + _BLOCK)
        offsets = Q[:, neighbors[rows]] - Q[:, centers[rows], np.newaxis]
        squared = np.sum(offsets * offsets, axis=3)
        far = squared.max(axis=0)
        out[rows] = far > _STRETCH**2 * squared.min(axis=0)
        # Past a jump in distance: a piece of fewer points than the neighbours has its
        # nearest in another piece, which its cells would otherwise reach out to.
        ordered = np.sort(far, axis=1)
        spacing = ordered[:, min(_GAP_NEIGHBOR, far.shape[1]) - 1:][:, :1]
        jump = ordered[:, 1:] > _APART**2 * np.maximum(ordered[:, :-1], spacing)
        first = np.where(jump.any(axis=1), jump.argmax(axis=1) + 1, far.shape[1])
        limit = np.take_along_axis(ordered, np.minimum(first, far.shape[1] - 1)[:, None],
                                   axis=1)
        out[rows] |= (far >= limit) & (first < far.shape[1])[:, None]
    return out


def _isolated(Q, neighbors):
    """Sites isolated from the cloud, as ``_ISOLATED`` says, in every pose, and the
    distance of each site's ``_ISOLATED_RANK``-th neighbour (its largest over the
    poses)."""
    rank = min(_ISOLATED_RANK, neighbors.shape[1])
    offsets = Q[:, neighbors[:, rank - 1]] - Q
    reach = np.sqrt(np.max(np.sum(offsets * offsets, axis=2), axis=0))
    ring = neighbors[:, :rank]
    isolated = reach > _ISOLATED * np.minimum(np.median(reach[ring], axis=1),
                                              _ISOLATED_CLOUD * np.median(reach))
    candidates = np.flatnonzero(isolated)
    if candidates.size:
        # The plane of the neighbour of the smallest reach: where the surface is (a
        # stray point's nearest neighbours may be other stray points).
        anchor = np.take_along_axis(ring[candidates], np.argmin(
            reach[ring[candidates]], axis=1)[:, np.newaxis], axis=1)[:, 0]
        near = Q[:, np.column_stack([anchor, neighbors[anchor, :min(
            _ISOLATED_PLANE, neighbors.shape[1]) - 1]])]
        centroid = near.mean(axis=2)
        spread = near - centroid[:, :, np.newaxis]
        normal = np.linalg.eigh(np.einsum("pnki,pnkj->pnij", spread, spread))[1][..., 0]
        offset = Q[:, candidates] - centroid
        height = np.abs(np.sum(offset * normal, axis=2))
        across = np.sqrt(np.maximum(np.sum(offset * offset, axis=2) - height**2, 0.0))
        isolated[candidates] = np.all(height > across, axis=0)
    return isolated, reach


def _join_isolated(mass, rows, cols, weights, Q, neighbors, isolated, reach):
    """Isolated sites get the median mass and weight sum of the neighbours they are
    joined to, the weight shared equally among them: a function then varies at them
    only as fast as elsewhere, and they add no mode of low frequency (their own
    cells, reaching out to the surface, are large and weakly joined to it). They
    are joined to those of their ``_ISOLATED_RANK`` nearest neighbours that are not
    isolated (joined to one another, stray points far out would join distant parts
    of the surface) and lie within twice the nearest one's ``reach`` of it (a stray
    point between two pieces joins one of them)."""
    n_sites = mass.size
    ring = neighbors[:, :min(_ISOLATED_RANK, neighbors.shape[1])]
    degree = np.bincount(rows, weights, minlength=n_sites) + np.bincount(
        cols, weights, minlength=n_sites)  # twice each site's weight sum
    centers = np.flatnonzero(isolated)
    members = ring[centers]
    joined = ~isolated[members]
    # A site all of whose neighbours are isolated is left as it is.
    found = joined.any(axis=1)
    centers, members, joined = centers[found], members[found], joined[found]
    nearest = members[np.arange(members.shape[0]), np.argmax(joined, axis=1)]
    offsets = Q[:, members] - Q[:, nearest, np.newaxis]
    apart = np.sqrt(np.max(np.sum(offsets * offsets, axis=3), axis=0))
    joined &= apart <= 2 * reach[nearest, np.newaxis]
    usable = np.where(joined, 1.0, np.nan)
    new_mass = np.nanmedian(mass[members] * usable, axis=1)
    new_degree = np.nanmedian(degree[members] * usable, axis=1)
    replaced = np.zeros(n_sites, dtype=bool)
    replaced[centers] = True
    # Their own cells' weights go; their neighbours' to them stay (a neighbour that
    # is itself off the surface may have no other).
    keep = ~replaced[rows]
    mass = mass.copy()
    mass[centers] = new_mass
    # Entries both ways, as two cells' half-weights: each pair gets (w_ij + w_ji) / 2
    # = share, and the site's weight sum is the median of its neighbours'.
    share = (new_degree / (2 * joined.sum(axis=1)))[:, np.newaxis] * np.ones(members.shape)
    centers = np.broadcast_to(centers[:, np.newaxis], members.shape)[joined]
    members, share = members[joined], share[joined]
    rows = np.concatenate([rows[keep], centers, members])
    cols = np.concatenate([cols[keep], members, centers])
    weights = np.concatenate([weights[keep], share, share])
    return mass, rows, cols, weights


def _mean_cells(Q, neighbors, names, tree, workers, exponent):
    """Cell masses and weight triplets of the sites, averaged over the poses.

    The cells of each pose are built from the same neighbours (and, where a
    cell is clipped by the hull of its neighbourhood in any pose, from
    ``_GROWTH`` times as many in every pose). ``exponent`` undoes the scaling
    of the points. Returns the masses and the rows, columns and weights.
    """
    n_poses, n_sites = Q.shape[:2]
    k = neighbors.shape[1]
    centers = np.arange(n_sites)
    frames = [_tangent_frames(Q[p], neighbors) for p in range(n_poses)]
    stretched = _stretched(Q, centers, neighbors)
    fits = [_height_fits(Q[p], neighbors, frames[p]) for p in range(n_poses)]
    ignored = [_ignored(Q[p], centers, neighbors, frames[p], stretched) for p in range(n_poses)]
    built = [_cells(Q[p], centers, neighbors, names, frames[p], ignored[p][0])
             for p in range(n_poses)]
    clipped = np.any([cells[-1] for cells in built], axis=0)
    grown = min(_GROWTH * k, n_sites - 1)
    redo = np.flatnonzero(clipped) if grown > k else np.zeros(0, dtype=np.intp)
    if redo.size:
        more = _nearest(Q, tree, redo, grown + 1, workers)[1][:, 1:]
        more_stretched = _stretched(Q, redo, more)
        # On a boundary, the planes of the rebuilt cells from their height functions.
        for p in range(n_poses):
            _turn_to_fits(Q[p], neighbors, frames[p], fits[p], redo, more)
    mass = np.zeros(n_sites)
    rows, cols, weights = [], [], []
    for p, (area, scale, r, c, w, _) in enumerate(built):
        # The distance of each site's 6th neighbour: its spacing.
        reach = np.linalg.norm(Q[p][neighbors[:, min(_GAP_NEIGHBOR, k) - 1]] - Q[p], axis=1)
        if redo.size:
            more_ignored, _ = _ignored(Q[p], redo, more, frames[p], more_stretched, n_near=k,
                                       middles=ignored[p][1])
            # The KD-tree of the sites is that of the first pose's.
            redo_area, redo_scale, redo_r, redo_c, redo_w, _ = _cells(
                Q[p], redo, more, names, frames[p], more_ignored, n_near=k, spacing=reach,
                tree=tree if p == 0 else None,
            )
            area[redo], scale[redo] = redo_area, redo_scale
            keep = ~clipped[r]
            r, c, w = (np.concatenate([a[keep], b]) for a, b in
                       ((r, redo_r), (c, redo_c), (w, redo_w)))
        coordinates = _frame_coordinates(Q[p], frames[p], r, c)
        lift = _lift(coordinates, r, fits[p])
        area = area * lift
        w = w * lift[r] * _on_fit(coordinates, r, fits[p], reach)
        with np.errstate(over="ignore"):
            mass += np.ldexp(area, 2 * (scale + exponent)) / n_poses
        rows.append(r)
        cols.append(c)
        weights.append(w / n_poses)
    return mass, *(np.concatenate(a) for a in (rows, cols, weights))


def _ignored(Q, centers, neighbors, frames, stretched, n_near=None, middles=None):
    """The neighbours that bound no cell of ``centers``, and the middles of their gaps.

    A neighbour is ignored if it is off the sheet of the site (see
    :func:`_off_surface`, with ``n_near`` passed on), or if the site is past
    the gap in height over the neighbour's own tangent plane (see
    :func:`_other_sheet`), whether or not the site is among the neighbour's
    neighbours: a site that one tangent plane puts on another sheet is not
    joined to it from the other side either. ``middles`` (n_sites, 2) are
    the heights of the middles of the gaps of all sites, in the units of
    ``Q``; without it, ``centers`` must be all the sites and they are
    computed. The test from the neighbour's side is left out of a row where
    it would leave fewer than ``_MIN_KEPT_BOTH_WAYS`` neighbours. Returns
    the ignored neighbours and the middles.
    """
    ignored = np.empty(neighbors.shape, dtype=bool)
    own_middles = np.empty((centers.size, 2))
    for start in range(0, centers.size, _BLOCK):
        block = neighbors[start : start + _BLOCK]
        own = centers[start : start + _BLOCK]
        x, y, z, scale = _tangent_coordinates(Q, Q[own], block, frames[own])
        ignored[start : start + _BLOCK], middle = _off_surface(
            x, y, z, Q[block] - Q[own, None, :], frames[block, :, 0],
            stretched[start : start + _BLOCK], n_near)
        own_middles[start : start + _BLOCK] = np.ldexp(middle, scale[:, None])
    if middles is None:
        middles = own_middles
    for start in range(0, centers.size, _BLOCK):
        block = neighbors[start : start + _BLOCK]
        own = centers[start : start + _BLOCK]
        # The site's height over each neighbour's plane, against that neighbour's gaps.
        height = np.sum((Q[own, None, :] - Q[block]) * frames[block, :, 0], axis=2)
        rows = ignored[start : start + _BLOCK]
        either = rows | (height >= middles[block, 0]) | (-height >= middles[block, 1])
        enough = (block.shape[1] - either.sum(axis=1)) >= _MIN_KEPT_BOTH_WAYS
        rows[enough] = either[enough]
    return ignored, middles


def _surrounded_discs(Q, frames, centers, scale, tree):
    """The test of :func:`_local_voronoi`'s ``holes`` for the rows ``centers`` (sites of
    ``Q``, their coordinates scaled by ``2**-scale``).

    A disc centred at ``(vx, vy)`` in a row's plane, through its site, is a hole
    where no site lies inside it and the sites within ``_AROUND`` times its
    radius of its centre, and within ``band`` of the row's plane (another sheet
    below an open boundary is none of the rim), lie all around it, leaving no
    angle wider than ``_SURROUNDED``. ``tree`` is a list holding the KD-tree of
    ``Q``, or empty: the tree is then built at the first call and kept in it.
    """

    def surrounded(rows, vx, vy, band):
        if not tree:
            tree.append(cKDTree(Q))
        site = centers[rows]
        normal, along_y, along_x = (frames[site, :, axis] for axis in range(3))
        dx, dy = np.ldexp(vx, scale[rows]), np.ldexp(vy, scale[rows])
        band = np.ldexp(band, scale[rows])
        centre = Q[site] + dx[:, None] * along_x + dy[:, None] * along_y
        radius = np.hypot(dx, dy)
        out = np.zeros(rows.size, dtype=bool)
        near = tree[0].query_ball_point(centre, _AROUND * radius, return_sorted=False)
        for i in range(rows.size):
            offsets = Q[near[i]] - centre[i]
            # Its own three sites lie on its circle, up to rounding.
            if np.any(np.einsum("ij,ij->i", offsets, offsets) < (_EMPTY * radius[i]) ** 2):
                continue
            offsets = offsets[np.abs(offsets @ normal[i]) <= band[i]]
            if len(offsets) >= 3:
                out[i] = _largest_gap(offsets[None], frames[site[i]][None])[0] < _SURROUNDED
        return out

    return surrounded


def _cells(Q, centers, neighbors, names, frames, ignored, n_near=None, spacing=None,
           tree=None):
    """Cell areas, weight triplets and clipped rows of ``centers``.

    ``frames`` are the tangent frames of all sites (from
    :func:`_tangent_frames`) and ``ignored`` the neighbours that bound no
    cell (from :func:`_ignored`); ``n_near`` is passed on to
    :func:`_local_voronoi`. The areas are returned as ``area * 2**(2 *
    scale)`` in the units of ``Q``, so that none under- or overflows.
    ``names`` are the point indices of the sites, for messages; ``spacing``
    (n_sites,), each site's spacing, tells sparser parts from holes (see
    :func:`_local_voronoi`), and with it holes are cut; ``tree`` is the KD-tree
    of ``Q`` if there is one (one is built where a hole needs it otherwise).
    """
    trees = [] if tree is None else [tree]  # shared by the blocks
    n_centers = centers.size
    mass = np.empty(n_centers)
    exponent = np.empty(n_centers, dtype=np.intp)
    clipped = np.empty(n_centers, dtype=bool)
    rows, cols, weights = [], [], []
    for start in range(0, n_centers, _BLOCK):
        block = neighbors[start : start + _BLOCK]
        own = centers[start : start + _BLOCK]
        x, y, _, scale = _tangent_coordinates(Q, Q[own], block, frames[own])
        area, r, c, w, cut = _local_voronoi(
            x, y, block, first=names[own], ignored=ignored[start : start + _BLOCK],
            n_near=n_near, spacing=None if spacing is None else (spacing, scale, spacing[own]),
            holes=None if spacing is None else _surrounded_discs(Q, frames, own, scale, trees),
        )
        mass[start : start + _BLOCK], exponent[start : start + _BLOCK] = area, scale
        clipped[start : start + _BLOCK] = cut
        rows.append(centers[start : start + _BLOCK][r])
        cols.append(c)
        weights.append(w)
    return mass, exponent, *(np.concatenate(a) for a in (rows, cols, weights)), clipped
