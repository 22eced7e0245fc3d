"""A Laplacian for point clouds: local Voronoi cells in estimated tangent planes."""

import os
import warnings

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ._laplacian import Laplacian
from ._validation import check_int, check_point_poses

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

# A neighbourhood whose convex hull has an area below this fraction of its
# squared radius is collinear up to rounding: its cell is not clipped to it.
_SOLID = 1e-9

# The number of angular sectors of the quick test for a cell inside the hull
# of its neighbourhood (see _inside_neighbourhood_hull).
_SECTORS = 6

# A cell clipped by the hull of its neighbourhood is built again from this
# many times as many neighbours: a cell in a sparse part of a closed surface
# then gets the neighbours that bound it, and a cell on the boundary of an
# open cloud a hull closer to the cloud's own.
_GROWTH = 4

# Points closer together than this fraction of the distance to their
# n_neighbors-th neighbour are merged into one site (as exact duplicates are).
_MERGE = 1e-6
_MERGE_ROUNDS = 3

# A neighbour that rises above the point's tangent plane by more than this
# times its distance in the plane (45 degrees), or sees the point so from its
# own plane, is across a thin gap or around a thin part: it is ignored, unless
# fewer than _MIN_KEPT neighbours would be left.
_STEEP = 1.0
_MIN_KEPT = 6

# A regrown cell (see _GROWTH) that reaches past its _REACH-th neighbour is
# clipped to the hull of its nearest n_neighbors neighbours, not of all: the
# hull of all reaches across the holes of an open surface. (A cell on the
# straight side of an open cloud reaches about as far as its 3rd neighbour.)
_REACH = 8

# The tangent plane of a point is that of its nearest this many neighbours
# (about six bound its cell, so they hold its ring and a few more): a wider
# neighbourhood reaches where the surface has turned away from the plane, as
# around a leg or an ear. Where that plane is more than 45 degrees (_STEEP)
# from the plane of all n_neighbors, the nearest lie along a curve rather than
# on a sheet (one ring of a tube sampled in rings much farther apart than the
# points of a ring), and the plane of all is taken.
_FRAME_NEIGHBORS = 10

# A cell's area and its weights are those of its projection to the tangent
# plane times the ratio of its local Delaunay triangles' areas on the fitted
# surface and in the plane (see _lift), at most this: beyond it the
# triangles span a fold or a gap.
_MAX_LIFT = 1.2

# The fan triangles of _lift reach this fraction of the way to the
# neighbours. A triangle to points at s times the distance d of the
# neighbours tilts by about k s d / 2 on a surface of curvature k; the mean
# squared tilt over a disk of the area of a regular hexagonal cell,
# (sqrt(3) / 2) d**2, is k**2 d**2 sqrt(3) / (4 pi); they match at s = 0.74.
_REACH_OF_FAN = 0.74

# The height function of a tangent plane is fitted to this many neighbours.
_FIT_NEIGHBORS = 20

# A neighbour is on the other side of a thin part (see _other_sheet) if a gap
# in height above or below the tangent plane wider than this fraction of the
# distance of the point's _GAP_NEIGHBOR-th neighbour separates it from the
# point.
_GAP = 0.5
_GAP_NEIGHBOR = 6

# Of several poses, a neighbour whose distance in one pose exceeds this many
# times its distance in another is not a neighbour on the surface.
_STRETCH = 2.0


def _points_of(points):
    """The (n_points, 3) array of ``points``, reading open3d clouds without importing open3d."""
    module = type(points).__module__ or ""
    if module.split(".")[0] == "open3d":
        if hasattr(points, "points"):  # open3d.geometry.PointCloud
            return np.asarray(points.points)
        if hasattr(points, "point"):  # open3d.t.geometry.PointCloud
            return points.point.positions.numpy()
    return points


def _scaled_offsets(P, centers, neighbors):
    """Offsets of the neighbours ``P[neighbors]`` from ``centers``, scaled row by row.

    Each neighbourhood is scaled by a power of two (exactly) to a largest
    offset coordinate in [0.5, 1), so that no square of an offset under- or
    overflows. Returns the offsets (n_centers, n_neighbors, 3) in these units
    and the exponents ``e`` (n_centers,): true lengths are ``2**e`` times as
    large.
    """
    offsets = P[neighbors] - centers[:, None, :]
    _, exponent = np.frexp(np.abs(offsets).max(axis=(1, 2)))
    return np.ldexp(offsets, -exponent[:, None, None]), exponent


def _tangent_coordinates(P, centers, neighbors, frames):
    """Coordinates of each point's neighbours in its tangent frame.

    ``centers`` are the points, ``P[neighbors]`` their neighbours and
    ``frames`` (n_centers, 3, 3) the points' frames from :func:`_frames`;
    coordinates are taken relative to the point, in the scaled units of
    :func:`_scaled_offsets`. Returns ``x, y`` (in the tangent plane) and
    ``z`` (along the normal) of shape (n_centers, n_neighbors) and the
    exponents of the scaling.
    """
    offsets, exponent = _scaled_offsets(P, centers, neighbors)
    planar = np.matmul(offsets, frames[:, :, [2, 1, 0]])
    return planar[:, :, 0], planar[:, :, 1], planar[:, :, 2], exponent


def _frames(Q, neighbors):
    """The principal axes of each site's neighbourhood, the normal first.

    The axes (columns of each (3, 3) frame) of the covariance of the site
    and its neighbours, by ascending variance: the last two span the
    estimated tangent plane and the first is its (unoriented) normal.
    """
    frames = np.empty((Q.shape[0], 3, 3))
    for start in range(0, Q.shape[0], _BLOCK):
        offsets, _ = _scaled_offsets(Q, Q[start : start + _BLOCK], neighbors[start : start + _BLOCK])
        centered = offsets - offsets.sum(axis=1, keepdims=True) / (offsets.shape[1] + 1)
        covariance = np.matmul(centered.transpose(0, 2, 1), centered)
        frames[start : start + _BLOCK] = np.linalg.eigh(covariance)[1]
    return frames


def _tangent_frames(Q, neighbors):
    """The frame of each site from its nearest ``_FRAME_NEIGHBORS`` neighbours, or from all.

    The nearest give the frame unless their normal makes an angle above
    ``arctan(_STEEP)`` with the normal of all the ``neighbors``; then (and
    where there are no more neighbours than the nearest) all of them do.
    """
    wide = _frames(Q, neighbors)
    if neighbors.shape[1] <= _FRAME_NEIGHBORS:
        return wide
    near = _frames(Q, neighbors[:, :_FRAME_NEIGHBORS])
    cosine = np.abs(np.sum(near[:, :, 0] * wide[:, :, 0], axis=1))
    curve = cosine < 1.0 / np.sqrt(1.0 + _STEEP**2)
    near[curve] = wide[curve]
    return near


def _other_sheet(x, y, z):
    """Neighbours beyond a gap in height above or below the point's tangent plane.

    Going away from the plane on either side, the heights ``z`` of the
    neighbours of a point on a smooth sheet follow each other closely; on a
    thin part the other side begins after a gap of about its thickness. The
    neighbours past the first gap wider than ``_GAP`` times the distance of
    the point's ``_GAP_NEIGHBOR``-th neighbour are marked.
    """
    distance = np.sqrt(x * x + y * y + z * z)
    j = min(_GAP_NEIGHBOR, x.shape[1]) - 1
    threshold = _GAP * np.partition(distance, j, axis=1)[:, j : j + 1]
    other = np.zeros(z.shape, dtype=bool)
    for side in (1.0, -1.0):
        height = side * z
        beyond = height > 0
        ordered = np.sort(np.where(beyond, height, np.inf), axis=1)
        with np.errstate(invalid="ignore"):
            steps = np.diff(np.concatenate([np.zeros((z.shape[0], 1)), ordered], axis=1), axis=1)
        wide = np.isfinite(steps) & (steps > threshold)
        first = np.where(wide.any(axis=1), wide.argmax(axis=1), z.shape[1])
        cut = np.take_along_axis(np.concatenate([ordered, np.full((z.shape[0], 1), np.inf)],
                                                axis=1), first[:, None], axis=1)
        other |= beyond & (height >= cut)
    return other


def _off_surface(x, y, z, offsets, normals, stretched):
    """Neighbours that are not on the point's sheet of the surface.

    ``x, y, z`` are the neighbours' coordinates in the point's frame (z along
    its normal), ``offsets`` (n_rows, n_neighbors, 3) their offsets from it,
    ``normals`` their own normals and ``stretched`` the neighbours whose
    distance changes too much between the poses. A neighbour is off the
    sheet if it rises more than ``_STEEP`` times its distance in the tangent
    plane above the point's plane, or the point above its plane (a point
    across a thin gap or around a thin part), or if it is stretched.
    """
    steep = (np.abs(z) > _STEEP * np.hypot(x, y)) | _other_sheet(x, y, z)
    across = np.abs(np.sum(offsets * normals, axis=2))
    along2 = np.maximum(np.sum(offsets * offsets, axis=2) - across * across, 0.0)
    off = steep | stretched | (across * across > _STEEP**2 * along2)
    # A neighbourhood too curved for the tests (the tip of a thin part) keeps
    # what its own plane accepts, or else every neighbour.
    for fallback in (steep | stretched, np.zeros_like(off)):
        few = (x.shape[1] - off.sum(axis=1)) < _MIN_KEPT
        off[few] = fallback[few]
    return off


def _stretched(Q, centers, neighbors):
    """Neighbours whose distance in one pose exceeds ``_STRETCH`` times that in another."""
    if Q.shape[0] == 1:
        return np.zeros(neighbors.shape, dtype=bool)
    offsets = Q[:, neighbors] - Q[:, centers, np.newaxis]
    squared = np.sum(offsets * offsets, axis=3)
    return squared.max(axis=0) > _STRETCH**2 * squared.min(axis=0)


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


def _cell_error(first, row, problem):
    """The error for the cell of row ``row``; ``first`` is row 0's point index, or all rows'."""
    i = int(first[row]) if np.ndim(first) else first + int(row)
    return ValueError(
        f"cannot build the tangent-plane Voronoi cell of point {i}: {problem}. A point cloud "
        "Laplacian needs a neighbourhood that spans a plane around each point."
    )


def _at_least_three(removable):
    """``removable``, but never leaving a row with fewer than three entries."""

    def guarded(ax, ay, count):
        drop, valid = removable(ax, ay, count)
        drop &= (count - drop.sum(axis=1) >= 3)[:, None]
        return drop, valid

    return guarded


def _sort_by_angle(ax, ay, kept, others):
    """Sort each row by angle around the origin (entries not kept last), ties by norm."""
    angle = np.where(kept, np.arctan2(ay, ax), 4.0)
    order = np.lexsort((ax * ax + ay * ay, angle), axis=1)
    return [np.take_along_axis(a, order, axis=1) for a in (ax, ay, *others)]


def _local_hulls(x, y):
    """Convex hull of the origin and its neighbours ``(x, y)``, row by row.

    The hull is found like the cell in :func:`_local_voronoi`: the points
    are sorted by angle around their centroid, which is inside the hull, and
    the points that make no left turn are removed. Returns the centroid
    ``(gx, gy)`` (n_rows,), the half-planes ``nx * zx + ny * zy <= h`` of the
    hull edges (outward normals, not normalized) as (n_rows, width) arrays
    with their ``count`` per row, and ``solid``: the rows whose hull has an
    area above ``_SOLID`` times the squared neighbourhood radius. The hull of
    a collinear neighbourhood is not solid.
    """
    n_rows = x.shape[0]
    px = np.concatenate([np.zeros((n_rows, 1)), x], axis=1)
    py = np.concatenate([np.zeros((n_rows, 1)), y], axis=1)
    gx, gy = px.mean(axis=1), py.mean(axis=1)
    rx, ry = _sort_by_angle(px - gx[:, None], py - gy[:, None], np.ones(px.shape, bool), ())
    count = np.full(n_rows, px.shape[1])
    (rx, ry), count = _prune((rx, ry), count, _at_least_three(_same_ray))
    (rx, ry), count = _prune((rx, ry), count, _at_least_three(_not_convex))
    valid = np.arange(rx.shape[1]) < count[:, None]
    sx, sy = _shift(rx, count, 1), _shift(ry, count, 1)
    # Counterclockwise edge from (rx, ry) to (sx, sy): its outward normal is (ey, -ex).
    nx, ny = np.where(valid, sy - ry, 0.0), np.where(valid, rx - sx, 0.0)
    h = nx * (rx + gx[:, None]) + ny * (ry + gy[:, None])
    area = 0.5 * np.sum(np.where(valid, rx * sy - ry * sx, 0.0), axis=1)
    radius2 = np.max(x * x + y * y, axis=1)
    solid = area > _SOLID * radius2
    return gx, gy, nx, ny, h, count, solid


def _local_voronoi(x, y, neighbors, first=0, ignored=None, n_near=None):
    """Voronoi cell of the origin among the projected neighbours, row by row.

    The cell is the intersection of the half-planes ``{z : 2 q . z <= |q|^2}``
    over the neighbours ``q = (x, y)``, clipped to the convex hull of the
    origin and its neighbours (which only changes the cells of points on or
    near the boundary of an open cloud) and to a square at the neighbourhood
    radius (which only bounds the cells of collinear neighbourhoods, whose
    hull has no area). Around a point ``c`` inside the cell every half-plane
    ``n . z <= h`` reads ``a . (z - c) <= 1`` with the polar-dual point
    ``a = n / (h - n . c)``; the cell's edges belong to the vertices of the
    convex hull of the dual points. ``c`` is the origin unless it is within a
    quarter of the nearest neighbour's distance of the hull's boundary; then
    it is moved towards the centroid of the neighbourhood by at most that
    much. Of dual points on one ray only the farthest is kept, and hull points
    on a chord (zero-length edges) are removed, so consecutive cell
    half-planes are never parallel. The cells are built without the hull
    first; those that :func:`_inside_neighbourhood_hull` cannot place inside
    it are built again with it; with ``n_near`` (the neighbours are more
    than the cell needs, to bound it where the cloud is sparse), a clipped
    cell that reaches past the ``_REACH``-th neighbour is clipped to the hull
    of the nearest ``n_near`` instead. Neighbours marked ``ignored`` bound no
    cell. ``first`` is the point index of row 0, or of every row, for
    messages.

    Returns the cell areas (n_points,); for every cell edge shared with a
    neighbour, the triplets ``(row, neighbour, weight)`` with weight
    ``edge length / distance``; and the rows whose cell has an edge on the
    hull of the neighbourhood (n_points,).
    """
    n_points, n_neighbors = x.shape
    squared = x * x + y * y
    radius2 = squared.max(axis=1, keepdims=True)
    usable = squared > (_MIN_PROJECTED**2) * radius2
    if ignored is not None:
        usable &= ~ignored
    if not np.all(usable.any(axis=1)):
        raise _cell_error(
            first, np.flatnonzero(~usable.any(axis=1))[0], f"all its {n_neighbors} neighbours project onto it in the estimated tangent plane"
        )
    first = np.asarray(first) if np.ndim(first) else first + np.arange(n_points)
    # The plain cells first; only those that may reach outside the hull of
    # their neighbourhood are built again, clipped to it.
    no_hull = np.zeros((n_points, 0))
    area, rows, cols, weight, reach2 = _cells_from_half_planes(
        x, y, neighbors, usable, squared, radius2, (no_hull,) * 3 + (no_hull > 0,),
        np.zeros((n_points, 1)), np.zeros((n_points, 1)), first,
    )
    clipped = np.zeros(n_points, dtype=bool)
    redo = np.flatnonzero(~_inside_neighbourhood_hull(x, y, usable, squared, reach2))
    if redo.size:
        cells = _hull_clipped_cells(x[redo], y[redo], neighbors[redo], usable[redo],
                                    squared[redo], radius2[redo], first[redo], None)
        area, rows, cols, weight, clipped = _replace_rows(
            (area, rows, cols, weight, clipped), redo, cells)
        if n_near is not None:
            # A clipped cell reaching past the _REACH-th neighbour reaches into
            # a hole that the hull spans: it is clipped to the hull of the
            # nearest n_near neighbours instead. The margin keeps a cell whose
            # vertex is that neighbour (a hull vertex) from flipping on rounding.
            far = redo[cells[4] > (1 + 1e-6) * squared[redo, min(_REACH, n_near) - 1]]
            if far.size:
                cells = _hull_clipped_cells(x[far], y[far], neighbors[far], usable[far],
                                            squared[far], radius2[far], first[far],
                                            n_near)
                area, rows, cols, weight, clipped = _replace_rows(
                    (area, rows, cols, weight, clipped), far, cells)
    return area, rows, cols, weight, clipped


def _replace_rows(cells, redo, new):
    """``cells`` (areas, rows, columns, weights, clipped) with rows ``redo`` from ``new``.

    ``new`` holds the areas, rows (numbered within ``redo``), columns,
    weights, squared reaches and clipped flags of the rows ``redo``.
    """
    area, rows, cols, weight, clipped = cells
    new_area, new_rows, new_cols, new_weight, _, new_clipped = new
    area, clipped = area.copy(), clipped.copy()
    area[redo], clipped[redo] = new_area, new_clipped
    keep = np.ones(area.size, dtype=bool)
    keep[redo] = False
    keep = keep[rows]
    return (area, np.concatenate([rows[keep], redo[new_rows]]),
            np.concatenate([cols[keep], new_cols]),
            np.concatenate([weight[keep], new_weight]), clipped)


def _hull_clipped_cells(x, y, neighbors, usable, squared, radius2, first, n_hull):
    """The cells of :func:`_local_voronoi` clipped to the hull of the first ``n_hull`` neighbours.

    Returns the areas, the weight triplets (rows numbered from 0), the
    squared distance of the farthest cell vertex from the origin and the
    rows whose cell has an edge on the hull.
    """
    # Neighbours off the sheet (see _off_surface) tell nothing of where it ends.
    gx, gy, hx, hy, hh, hull_count, solid = _local_hulls(
        np.where(usable, x, 0.0)[:, :n_hull], np.where(usable, y, 0.0)[:, :n_hull])
    in_hull = solid[:, None] & (np.arange(hx.shape[1]) < hull_count[:, None])
    # Distance of the origin from the hull's boundary, and of the nearest neighbour.
    with np.errstate(divide="ignore", invalid="ignore"):
        margin = np.min(np.where(in_hull, hh / np.hypot(hx, hy), np.inf), axis=1)
    nearest = np.sqrt(np.min(np.where(usable, squared, np.inf), axis=1))
    step = 0.25 * nearest
    moved = solid & (margin < step)
    towards = np.where(moved, np.minimum(1.0, step / np.maximum(np.hypot(gx, gy), 1e-300)), 0.0)
    return _cells_from_half_planes(
        x, y, neighbors, usable, squared, radius2, (hx, hy, hh, in_hull),
        (towards * gx)[:, None], (towards * gy)[:, None], first, clipped=True,
    )


def _inside_neighbourhood_hull(x, y, usable, squared, reach2):
    """Rows whose cell, within ``sqrt(reach2)`` of the origin, is surely inside the hull.

    A sufficient test: of the usable neighbours in each of ``_SECTORS`` equal
    angular sectors take the farthest; if these surround the origin (every
    angle between consecutive ones below pi), the fan of triangles they form
    with it lies in the hull, and so does the disk around the origin out to
    the nearest line through two consecutive ones.
    """
    n_rows = x.shape[0]
    rows = np.arange(n_rows)
    sector = np.floor((np.arctan2(y, x) + np.pi) * (_SECTORS / (2 * np.pi))).astype(np.intp)
    sector = np.minimum(sector, _SECTORS - 1)
    px, py = np.empty((n_rows, _SECTORS)), np.empty((n_rows, _SECTORS))
    found = np.empty((n_rows, _SECTORS), dtype=bool)
    for s in range(_SECTORS):
        masked = np.where(usable & (sector == s), squared, -1.0)
        j = masked.argmax(axis=1)
        found[:, s] = masked[rows, j] > 0
        px[:, s], py[:, s] = x[rows, j], y[rows, j]
    (px, py), count = _compact((px, py), found)
    qx, qy = _shift(px, count, 1), _shift(py, count, 1)
    valid = np.arange(px.shape[1]) < count[:, None]
    cross = px * qy - py * qx
    surrounded = (count >= 3) & np.all(~valid | (cross > 0), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        distance2 = cross * cross / ((qx - px) ** 2 + (qy - py) ** 2)
    reach = np.min(np.where(valid, distance2, np.inf), axis=1)
    return surrounded & (reach2 < (1 - 1e-9) * reach)


def _cells_from_half_planes(x, y, neighbors, usable, squared, radius2, hull, cx, cy, first,
                            clipped=False):
    """The cells of :func:`_local_voronoi`, with the hull half-planes given.

    ``hull`` is ``(hx, hy, hh, in_hull)``, the half-planes ``hx * zx + hy *
    zy <= hh`` where ``in_hull``; ``(cx, cy)`` (n_rows, 1) the points the
    duals are taken around. Returns the areas, the weight triplets, the
    squared distance of the farthest cell vertex from the origin and, with
    ``clipped``, the rows whose cell has an edge on the hull.
    """
    n_points, n_neighbors = x.shape
    hx, hy, hh, in_hull = hull
    radius = np.sqrt(radius2)
    zero, one = np.zeros_like(radius), np.ones_like(radius)
    nx = np.concatenate([x, hx, one, zero, -one, zero], axis=1)
    ny = np.concatenate([y, hy, zero, one, zero, -one], axis=1)
    h = np.concatenate([0.5 * squared, hh, radius, radius, radius, radius], axis=1)
    kept = np.concatenate([usable, in_hull, np.ones((n_points, 4), dtype=bool)], axis=1)
    inverse_distance = np.concatenate(
        [np.where(usable, 1.0 / np.sqrt(np.where(usable, squared, 1.0)), 0.0),
         np.zeros(hx.shape), np.zeros((n_points, 4))], axis=1)
    label = np.concatenate([neighbors, np.full(hx.shape, -1), np.full((n_points, 4), -2)], axis=1)
    offset = h - (nx * cx + ny * cy)
    outside = np.flatnonzero(np.any(kept & ~(offset > 0), axis=1))
    if outside.size:
        # The moved point is not strictly inside a (very thin) hull, up to
        # rounding: such a cell is bounded by the square instead of the hull.
        kept[outside, n_neighbors : n_neighbors + hx.shape[1]] = False
        cx[outside], cy[outside] = 0.0, 0.0
        offset[outside] = h[outside]
    with np.errstate(divide="ignore"):
        scale = np.where(kept, 1.0 / np.where(kept, offset, 1.0), 0.0)
    ax, ay, label, inverse_distance = _sort_by_angle(
        scale * nx, scale * ny, kept, (label, inverse_distance)
    )
    count = kept.sum(axis=1)
    arrays = (ax, ay, label, inverse_distance)
    arrays, count = _prune(arrays, count, _same_ray)
    (ax, ay, label, inverse_distance), count = _prune(arrays, count, _not_convex)

    # Vertex k of the cell is where the lines of hull points k and k + 1 meet.
    valid = np.arange(ax.shape[1]) < count[:, None]
    bx, by = _shift(ax, count, 1), _shift(ay, count, 1)
    det = ax * by - ay * bx
    sine2 = _MIN_SINE**2 * (ax * ax + ay * ay) * (bx * bx + by * by)
    degenerate = valid & ~((det > 0) & (det * det > sine2))
    if degenerate.any():
        row = np.flatnonzero(degenerate.any(axis=1))[0]
        raise _cell_error(first, row, "two consecutive half-planes of its cell are parallel")
    det = np.where(valid, det, 1.0)
    vx = np.where(valid, (by - ay) / det, 0.0)
    vy = np.where(valid, (ax - bx) / det, 0.0)
    ux, uy = _shift(vx, count, -1), _shift(vy, count, -1)
    area = 0.5 * np.sum(np.where(valid, ux * vy - uy * vx, 0.0), axis=1)
    shared = valid & (label >= 0)
    # Edge of hull point k runs from vertex k - 1 to vertex k.
    weight = np.hypot(vx - ux, vy - uy)[shared] * inverse_distance[shared]
    rows = np.nonzero(shared)[0]
    bad = ~(np.isfinite(area) & (area > 0))
    if bad.any() or not np.all(np.isfinite(weight)):
        row = np.flatnonzero(bad)[0] if bad.any() else rows[~np.isfinite(weight)][0]
        raise _cell_error(first, row, "its area or an edge length is not a finite positive number")
    # Cell vertices relative to the origin of the tangent plane.
    reach2 = np.max(np.where(valid, (vx + cx) ** 2 + (vy + cy) ** 2, 0.0), axis=1)
    if not clipped:
        return area, rows, label[shared], weight, reach2
    return area, rows, label[shared], weight, reach2, np.any(valid & (label == -1), axis=1)


def knn_laplacian(points, *, n_neighbors=30, n_jobs=None):
    """A Laplacian for a point cloud sampled from a surface.

    Each point gets the Voronoi cell of its neighbourhood in an estimated
    tangent plane; the cell area is its mass and the cell edges give the
    weights, which are the cotangent weights of the local Delaunay
    triangulation. The result approximates the Laplace-Beltrami operator of
    the sampled surface with the conventions of :func:`cotangent_laplacian`.

    Parameters
    ----------
    points : array-like of shape (n_points, 3) or (n_poses, n_points, 3), or open3d PointCloud
        Point positions, or an ``open3d.geometry.PointCloud`` (or
        ``open3d.t.geometry.PointCloud``; open3d is never imported), or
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
    ValueError
        If ``points`` has the wrong shape (or its poses different numbers of
        points), no pose, is not finite or holds fewer than 3 distinct
        points; or if a cell area is too small or too large for double
        precision (rescale the points).

    Warns
    -----
    UserWarning
        If points coincide (or nearly: closer than ``1e-6`` times the
        distance to their ``n_neighbors``-th neighbour) and are merged, or if
        the cloud has no more than ``n_neighbors`` distinct points.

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
       (which then lie along a curve, as one ring of a tube sampled in
       rings far apart). The neighbours are projected to it, giving planar
       offsets ``q_j`` from ``p_i``. A neighbour that rises above the plane
       by more than its distance in the plane (45 degrees), or above whose
       own plane ``p_i`` rises so, is ignored: it lies across a thin gap
       (the other leg, the other lip) or around a thin part (the far side of
       a tail), not on the sheet of the surface through ``p_i``; so is a
       neighbour past the first gap in height above or below the plane
       wider than half the distance of the 6th neighbour (the other side
       of a thin part). Where this would leave fewer than 6 neighbours (the
       tip of a thin part), only the tests in the plane of ``p_i`` apply,
       or none.
    2. The cell of ``p_i`` is its Voronoi cell among the ``q_j``, the
       intersection of the half-planes ``2 q_j . z <= |q_j|^2``. It is found
       for all points at once: the polar-dual points ``2 q_j / |q_j|^2`` are
       sorted by angle and the points that are no hull vertex are removed in
       vectorized passes; the hull vertices are the half-planes that bound
       the cell. The cell is clipped to the convex hull of the point and its
       neighbours, which changes only the cells on or near the boundary of
       an open cloud; such a cell is built again from ``4 * n_neighbors``
       neighbours, which bound it where a closed surface is sparse; if it
       then reaches past its 8th neighbour, into a hole that the larger hull
       spans, it is clipped to the hull of its nearest ``n_neighbors``.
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
       and mass the projection shrinks alike.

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
    sum to 0.991 of the area (0.960 in the tangent planes).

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
        close = distances[:, 1:] <= _MERGE * distances[:, -1:]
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
    pose is at least as far as the ``k``-th nearest found; rows for which it
    is not get twice as many, until it is. Returns the distances and the
    sites (n_centers, k), nearest first, the center itself in column 0.
    """
    n_poses, n_sites = Q.shape[:2]
    if n_poses == 1:
        return tree.query(Q[0, centers], k, workers=workers)
    distances = np.empty((centers.size, k))
    neighbors = np.empty((centers.size, k), dtype=np.intp)
    todo = np.arange(centers.size)
    count = min(2 * k, n_sites)
    while todo.size:
        reach, candidates = tree.query(Q[0, centers[todo]], count, workers=workers)
        offsets = Q[:, candidates] - Q[:, centers[todo], np.newaxis]
        largest = np.sqrt(np.max(np.sum(offsets * offsets, axis=3), axis=0))
        order = np.argsort(largest, axis=1, kind="stable")[:, :k]
        distances[todo] = np.take_along_axis(largest, order, axis=1)
        neighbors[todo] = np.take_along_axis(candidates, order, axis=1)
        if count == n_sites:
            break
        todo = todo[reach[:, -1] < distances[todo, -1]]
        count = min(2 * count, n_sites)
    return distances, neighbors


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
    built = [_cells(Q[p], centers, neighbors, names, frames[p], stretched)
             for p in range(n_poses)]
    clipped = np.any([cells[-1] for cells in built], axis=0)
    grown = min(_GROWTH * k, n_sites - 1)
    redo = np.flatnonzero(clipped) if grown > k else np.zeros(0, dtype=np.intp)
    if redo.size:
        more = _nearest(Q, tree, redo, grown + 1, workers)[1][:, 1:]
        more_stretched = _stretched(Q, redo, more)
    mass = np.zeros(n_sites)
    rows, cols, weights = [], [], []
    for p, (area, scale, r, c, w, _) in enumerate(built):
        if redo.size:
            redo_area, redo_scale, redo_r, redo_c, redo_w, _ = _cells(
                Q[p], redo, more, names, frames[p], more_stretched, n_near=k
            )
            area[redo], scale[redo] = redo_area, redo_scale
            keep = ~clipped[r]
            r, c, w = (np.concatenate([a[keep], b]) for a, b in
                       ((r, redo_r), (c, redo_c), (w, redo_w)))
        lift = _lift(Q[p], frames[p], r, c, _height_fits(Q[p], neighbors, frames[p]))
        area = area * lift
        w = w * lift[r]
        with np.errstate(over="ignore"):
            mass += np.ldexp(area, 2 * (scale + exponent)) / n_poses
        rows.append(r)
        cols.append(c)
        weights.append(w / n_poses)
    return mass, *(np.concatenate(a) for a in (rows, cols, weights))


def _height_fits(Q, neighbors, frames):
    """Quadratic height functions over the sites' tangent planes.

    ``z = c0 + u x + v y + a x**2 + b x y + c y**2`` fitted (least squares)
    to the site and its nearest ``_FIT_NEIGHBORS`` neighbours on its sheet (see
    :func:`_off_surface`: not steep, not past a gap in height), in the units
    of ``Q``. Returns the coefficients (n_sites, 6), NaN where fewer than 8
    neighbours are left for the fit.
    """
    n_sites = Q.shape[0]
    fits = np.full((n_sites, 6), np.nan)
    for start in range(0, n_sites, _BLOCK):
        block = slice(start, start + _BLOCK)
        nb = neighbors[block]
        offsets = Q[nb] - Q[block, None, :]
        f = frames[block]
        x = np.sum(offsets * f[:, None, :, 2], axis=2)
        y = np.sum(offsets * f[:, None, :, 1], axis=2)
        z = np.sum(offsets * f[:, None, :, 0], axis=2)
        use = ~((np.abs(z) > _STEEP * np.hypot(x, y)) | _other_sheet(x, y, z))
        use &= np.cumsum(use, axis=1) <= _FIT_NEIGHBORS
        ones = np.ones_like(x)
        design = np.stack([ones, x, y, x * x, x * y, y * y], axis=2) * use[:, :, None]
        # The site itself, at height 0.
        site = np.zeros((x.shape[0], 1, 6))
        site[:, 0, 0] = 1.0
        design = np.concatenate([site, design], axis=1)
        target = np.concatenate([np.zeros((x.shape[0], 1)), z * use], axis=1)
        # Scale the columns so that the normal equations are well conditioned.
        r = np.sqrt(np.max(np.where(use, x * x + y * y, 0.0), axis=1))
        r = np.where(r > 0, r, 1.0)
        unit = np.stack([np.ones_like(r), r, r, r * r, r * r, r * r], axis=1)
        scaled = design / unit[:, None, :]
        normal = np.matmul(scaled.transpose(0, 2, 1), scaled)
        rhs = np.matmul(scaled.transpose(0, 2, 1), target[:, :, None])[:, :, 0]
        enough = use.sum(axis=1) >= 8
        normal[~enough] = np.eye(6)
        coef = np.linalg.solve(normal + 1e-9 * np.eye(6), rhs[:, :, None])[:, :, 0] / unit
        coef[~enough] = np.nan
        fits[block] = coef
    return fits


def _lift(Q, frames, rows, cols, fits):
    """How much more area each cell's fan of triangles has on the surface than in its plane.

    ``rows`` and ``cols`` are the weight triplets' sites and neighbours: the
    neighbours that bound each cell. Taken in order of angle around the site,
    consecutive ones (less than pi apart) form with it the triangles of its
    local Delaunay triangulation. Projected to the tangent plane they shrink
    where the surface curves away from the plane or the plane is tilted
    against the surface. The triangles are lifted to the site's height
    function ``fits`` (from :func:`_height_fits`; where it is undetermined, to
    the points themselves), and the ratio of their areas there and in the
    plane, within ``[1, _MAX_LIFT]``, is returned for each site (1 without a
    triangle). The cell's mass and its weights are both multiplied by it: a
    function that varies only along a thin tube has the same energy and mass
    in the projected cells up to one factor, the shrinking across the tube,
    and lifting the mass alone would change its eigenvalue by that factor.
    """
    offsets = Q[cols] - Q[rows]
    x = np.sum(offsets * frames[rows, :, 2], axis=1)
    y = np.sum(offsets * frames[rows, :, 1], axis=1)
    angle = np.arctan2(y, x)
    order = np.lexsort((angle, rows))
    rows, offsets, x, y, angle = rows[order], offsets[order], x[order], y[order], angle[order]
    # The points at _REACH_OF_FAN of the way to the neighbours on the fitted
    # surface, relative to the site on it: the triangles' planes then turn
    # away from the tangent plane as much as the surface does on average over
    # the cell.
    _, u, v, a, b, c = fits[rows].T
    x, y = _REACH_OF_FAN * x, _REACH_OF_FAN * y
    z = u * x + v * y + a * x * x + b * x * y + c * y * y
    fitted = np.isfinite(z)
    offsets = np.where(fitted[:, None], np.stack([x, y, np.where(fitted, z, 0.0)], axis=1),
                       _REACH_OF_FAN * offsets)
    # The next neighbour around the same site, the last one followed by the first.
    following = np.arange(1, rows.size + 1)
    end = np.searchsorted(rows, rows, side="right")
    following = np.where(following == end, np.searchsorted(rows, rows, side="left"), following)
    gap = np.mod(angle[following] - angle, 2 * np.pi)
    fan = (gap > 0) & (gap < np.pi)
    planar = np.where(fan, np.abs(x * y[following] - y * x[following]), 0.0)
    spatial = np.where(fan, np.linalg.norm(np.cross(offsets, offsets[following]), axis=1), 0.0)
    n_sites = Q.shape[0]
    planar = np.bincount(rows, weights=planar, minlength=n_sites)
    spatial = np.bincount(rows, weights=spatial, minlength=n_sites)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = spatial / planar
    return np.where((planar > 0) & np.isfinite(ratio), np.clip(ratio, 1.0, _MAX_LIFT), 1.0)


def _cells(Q, centers, neighbors, names, frames, stretched, n_near=None):
    """Cell areas, weight triplets and clipped rows of ``centers``.

    ``frames`` are the tangent frames of all sites (from
    :func:`_tangent_frames`) and ``stretched`` the neighbours to ignore
    for the poses' sake; ``n_near`` is passed on to :func:`_local_voronoi`.
    The areas are returned as ``area * 2**(2 * scale)`` in the units of
    ``Q``, so that none under- or overflows. ``names`` are the point indices
    of the sites, for messages.
    """
    n_centers = centers.size
    mass = np.empty(n_centers)
    exponent = np.empty(n_centers, dtype=np.intp)
    clipped = np.empty(n_centers, dtype=bool)
    rows, cols, weights = [], [], []
    for start in range(0, n_centers, _BLOCK):
        block = neighbors[start : start + _BLOCK]
        own = centers[start : start + _BLOCK]
        x, y, z, scale = _tangent_coordinates(Q, Q[own], block, frames[own])
        ignored = _off_surface(x, y, z, Q[block] - Q[own, None, :], frames[block, :, 0],
                               stretched[start : start + _BLOCK])
        area, r, c, w, cut = _local_voronoi(
            x, y, block, first=names[own], ignored=ignored, n_near=n_near
        )
        mass[start : start + _BLOCK], exponent[start : start + _BLOCK] = area, scale
        clipped[start : start + _BLOCK] = cut
        rows.append(centers[start : start + _BLOCK][r])
        cols.append(c)
        weights.append(w)
    return mass, exponent, *(np.concatenate(a) for a in (rows, cols, weights)), clipped
