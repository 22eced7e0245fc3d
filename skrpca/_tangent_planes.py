"""Tangent planes of a point cloud: frames, the neighbours on a point's sheet, the lift of its
cell from the plane to a fitted height function, and the weights softened off that function."""

import numpy as np

# Points are processed in blocks of this many, which bounds the memory of the
# (block, n_neighbors) work arrays without costing speed.
_BLOCK = 32768

# A neighbour that rises above the point's tangent plane by more than this
# times its distance in the plane (45 degrees), or sees the point so from its
# own plane, is across a thin gap or around a thin part: it is ignored, unless
# fewer than _MIN_KEPT neighbours would be left.
_STEEP = 1.0
_MIN_KEPT = 6
# The distance in the plane of those tests is taken as at least this times the
# point's 6th-neighbour distance: a neighbour close to the point, whom noise or
# near-duplication lifts steeply, is on its sheet.
_STEEP_FLOOR = 0.15

# The tangent plane of a point is that of its nearest this many neighbours
# (about six bound its cell, so they hold its ring and a few more): a wider
# neighbourhood reaches where the surface has turned away from the plane, as
# around a leg or an ear. Where that plane is more than 45 degrees (_STEEP)
# from the plane of all n_neighbors, and the nearest lie along a curve rather
# than on a sheet (one ring of a tube sampled in rings much farther apart than
# the points of a ring: the neighbourhood reaches farther than the point's 6th
# neighbour above and below their plane, or their middle variance is below
# _LINE times the largest, or they leave a gap of more than half a turn around
# the point), or where they are no sheet (their least variance above _FLAT
# times the middle one), the plane of all is taken.
_FRAME_NEIGHBORS = 10
_LINE = 0.1
_FLAT = 0.1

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

# A site whose neighbourhood leaves an angle wider than this around it in its
# plane lies on a boundary (about pi there; 2 pi / 3 leaves room for the plane's
# tilt); where the plane of its height function is level with that function's
# fit again to within _SETTLED degrees, that plane is taken (see _turn_to_fits).
_ONE_SIDED = 2 * np.pi / 3
_SETTLED = 2.0

# The height function of a tangent plane is fitted to this many neighbours, and
# fitted again without those farther from the first fit than this many times the
# median of their distances to it.
_FIT_NEIGHBORS = 20
_TRIM = 1.5

# ... but only those farther from it than this fraction of the distance of the
# point's _GAP_NEIGHBOR-th neighbour: on a smooth sheet the fit's error is far
# below the spacing, and the fit stays that of all the neighbours.
_TRIM_FLOOR = 0.2

# A neighbour is on the other side of a thin part (see _other_sheet) if a gap
# in height above or below the tangent plane wider than this fraction of the
# distance of the point's _GAP_NEIGHBOR-th neighbour separates it from the
# point.
_GAP = 0.4
_GAP_NEIGHBOR = 6

# Where half of a point's nearest neighbours are on the other side of a part
# about as thin as the spacing, their principal axes are tilted, and the other
# side is neither steep nor past a gap over the tilted plane. Where the
# neighbourhood is thick (its least variance above _SHEET_THICK times the
# middle one; a smooth sheet sampled finely has about 1e-3), the plane is
# fitted again through the point itself, to its nearest _SHEET_NEIGHBORS
# neighbours weighted by exp(-(height / width)**2), the width _SHEET_WIDTH
# times the distance of its _GAP_NEIGHBOR-th neighbour, in _SHEET_ROUNDS
# rounds, from the principal normal and from the mean of the neighbours'
# normals (which tilt every way, so that their mean tilts less); of the two
# the plane with the larger total weight is kept. It replaces the principal
# plane where it puts at least _SHEET_OTHER of the nearest _SHEET_NEIGHBORS
# past a gap in height (see _other_sheet), if these lie on a sheet parallel
# to it (the spread of their heights at most _SHEET_PARALLEL times the least)
# and it is within _SHEET_TURN degrees of the plane of all the neighbours
# (the plane of one ring of a coarse tube puts the next rings past a gap,
# parallel to it). This is done _SHEET_PASSES times, the second from the
# planes of the first.
_SHEET_NEIGHBORS = 20
_SHEET_WIDTH = 0.15
_SHEET_ROUNDS = 3
_SHEET_OTHER = 2
_SHEET_PASSES = 2
_SHEET_THICK = 0.03
_SHEET_TURN = 45.0
_SHEET_PARALLEL = 0.5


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
    Returns the frames and the variances (n_sites, 3).
    """
    frames = np.empty((Q.shape[0], 3, 3))
    variances = np.empty((Q.shape[0], 3))
    for start in range(0, Q.shape[0], _BLOCK):
        offsets, _ = _scaled_offsets(Q, Q[start : start + _BLOCK], neighbors[start : start + _BLOCK])
        centered = offsets - offsets.sum(axis=1, keepdims=True) / (offsets.shape[1] + 1)
        covariance = np.matmul(centered.transpose(0, 2, 1), centered)
        variances[start : start + _BLOCK], frames[start : start + _BLOCK] = np.linalg.eigh(covariance)
    return frames, variances


def _tangent_frames(Q, neighbors):
    """The frame of each site from its nearest ``_FRAME_NEIGHBORS`` neighbours, or from all.

    The nearest give the frame unless their normal makes an angle above
    ``arctan(_STEEP)`` with the normal of all the ``neighbors`` and they are
    no sheet with another beside it on one side (see ``_FRAME_NEIGHBORS``);
    then (and where there are no more neighbours than the nearest) all of
    them do.
    Where the neighbourhood of the nearest is thick, a plane fitted to the
    site's own sheet (see :func:`_sheet_frames`) is taken if it puts
    ``_SHEET_OTHER`` or more of the nearest ``_SHEET_NEIGHBORS`` neighbours
    past a gap in height, on a parallel sheet, and is within
    ``_SHEET_TURN`` degrees of the plane of all the ``neighbors``.
    """
    wide, wide_variances = _frames(Q, neighbors)
    if neighbors.shape[1] <= _FRAME_NEIGHBORS:
        return wide
    near, variances = _frames(Q, neighbors[:, :_FRAME_NEIGHBORS])
    cosine = np.abs(np.sum(near[:, :, 0] * wide[:, :, 0], axis=1))
    curve = cosine < 1.0 / np.sqrt(1.0 + _STEEP**2)
    # ... unless the nearest lie on a sheet, with a wider neighbourhood that
    # reaches past it on one side only: a plate two or three spacings thick,
    # whose other face tilts the plane of all. A curve is no such sheet: the
    # neighbourhood reaches past their plane on both sides (the rings before and
    # after), they lie nearly on a line, or they leave a gap of more than half a
    # turn around the point (an arc of the end ring of a tube); nor is a point off
    # the sheet of its nearest (a stray point, a thin part sampled coarsely), whose
    # least variance is above _FLAT times the middle one.
    rows = np.flatnonzero(curve)
    offsets = Q[neighbors[rows]] - Q[rows, np.newaxis]
    height = np.einsum("rkc,rc->rk", offsets, near[rows, :, 0])
    reach = np.linalg.norm(offsets[:, _GAP_NEIGHBOR - 1], axis=1)
    # The nearest surround the point in their plane on a sheet; on one ring of a
    # tube they lie along it, to one side of its tangent (an arc, at an end ring).
    gap = _largest_gap(offsets[:, :_FRAME_NEIGHBORS], near[rows])
    curve[rows] = ((height.max(axis=1) > reach) & (height.min(axis=1) < -reach)) | (
        variances[rows, 1] < _LINE * variances[rows, 2]) | (
        variances[rows, 0] > _FLAT * variances[rows, 1]) | (gap > np.pi)
    near[curve], variances[curve] = wide[curve], wide_variances[curve]
    # Only a neighbourhood that is thick against its width can hold two sheets.
    rows = np.flatnonzero(variances[:, 0] > _SHEET_THICK * variances[:, 1])
    count = min(_SHEET_NEIGHBORS, neighbors.shape[1])
    for _ in range(_SHEET_PASSES):
        if not rows.size:
            break
        sheet = _sheet_frames(Q, neighbors, near, rows)
        after, parallel = _count_other_sheet(Q[rows], neighbors[rows, :count], sheet, Q)
        turned = np.abs(np.sum(sheet[:, :, 0] * wide[rows, :, 0], axis=1))
        better = (after >= _SHEET_OTHER) & parallel & (turned >= np.cos(np.radians(_SHEET_TURN)))
        near[rows[better]] = sheet[better]
    return near


def _largest_gap(offsets, frames):
    """The widest angle around each site between consecutive ``offsets`` (n, k, 3) of
    its neighbours, in the plane of its frame (``frames``, n x 3 x 3): about pi where
    they lie on one side of it, as on a boundary."""
    along = np.einsum("rkc,rcd->rkd", offsets, frames[:, :, 1:])
    angle = np.sort(np.arctan2(along[..., 1], along[..., 0]), axis=1)
    return np.max(np.diff(np.concatenate([angle, angle[:, :1] + 2 * np.pi], axis=1), axis=1),
                  axis=1)


def _count_other_sheet(centers, neighbors, frames, Q):
    """How many of the ``neighbors`` (sites of ``Q``) of ``centers`` :func:`_other_sheet` marks.

    Also returns whether the marked ones lie on a sheet parallel to the
    plane: the spread of their distances from the plane is at most
    ``_SHEET_PARALLEL`` times the least of them.
    """
    count = np.empty(centers.shape[0], dtype=np.intp)
    parallel = np.empty(centers.shape[0], dtype=bool)
    for start in range(0, centers.shape[0], _BLOCK):
        block = slice(start, start + _BLOCK)
        x, y, z, _ = _tangent_coordinates(Q, centers[block], neighbors[block], frames[block])
        other = _other_sheet(x, y, z)[0]
        count[block] = other.sum(axis=1)
        height = np.abs(z)
        low = np.min(np.where(other, height, np.inf), axis=1)
        high = np.max(np.where(other, height, 0.0), axis=1)
        parallel[block] = high - low <= _SHEET_PARALLEL * low
    return count, parallel


def _sheet_frames(Q, neighbors, frames, rows):
    """Frames of planes through each site fitted to the neighbours near them.

    From a starting normal ``n``, each round weighs the nearest
    ``_SHEET_NEIGHBORS`` neighbours by ``exp(-(h / w)**2)``, ``h`` their
    height ``n . q`` over the plane through the site and ``w`` the width
    (``_SHEET_WIDTH`` times the distance of the ``_GAP_NEIGHBOR``-th
    neighbour), and takes the eigenvectors of ``sum weight q q^T`` (by
    ascending eigenvalue, the normal first). The start is the normal of
    ``frames`` and the leading axis of the sum of ``n_j n_j^T`` over the
    site and its nearest ``_FRAME_NEIGHBORS`` neighbours; of the two
    results the one whose weights sum higher is returned, for the sites
    ``rows``.
    """
    count = min(_SHEET_NEIGHBORS, neighbors.shape[1])
    normals = frames[:, :, 0]
    around = np.concatenate([rows[:, None], neighbors[rows, :_FRAME_NEIGHBORS]], axis=1)
    out = np.empty((rows.size, 3, 3))
    for start in range(0, rows.size, _BLOCK):
        block = slice(start, start + _BLOCK)
        site = rows[block]
        q, _ = _scaled_offsets(Q, Q[site], neighbors[site, :count])
        width = _SHEET_WIDTH * _reach(np.sqrt(np.sum(q * q, axis=2)))
        mean = normals[around[block]]
        mean = np.linalg.eigh(np.matmul(mean.transpose(0, 2, 1), mean))[1][:, :, -1]
        best, best_weight = None, None
        for normal in (normals[site], mean):
            for _ in range(_SHEET_ROUNDS):
                height = np.matmul(q, normal[:, :, None])[:, :, 0]
                weight = np.exp(-((height / width) ** 2))
                moments = np.matmul(q.transpose(0, 2, 1), q * weight[:, :, None])
                frame = np.linalg.eigh(moments)[1]
                normal = frame[:, :, 0]
            height = np.matmul(q, normal[:, :, None])[:, :, 0]
            total = np.exp(-((height / width) ** 2)).sum(axis=1)
            if best is None:
                best, best_weight = frame, total
            else:
                best[total > best_weight] = frame[total > best_weight]
        out[block] = best
    return out


def _other_sheet(x, y, z, n_near=None, reach=None):
    """Neighbours beyond a gap in height above or below the point's tangent plane.

    Going away from the plane on either side, the heights ``z`` of the
    neighbours of a point on a smooth sheet follow each other closely; on a
    thin part the other side begins after a gap of about its thickness. The
    first gap wider than ``_GAP`` times the distance of the point's
    ``_GAP_NEIGHBOR``-th neighbour is sought among the nearest ``n_near``
    neighbours (all if None; the columns are nearest first), and every
    neighbour beyond its middle is marked: a wider neighbourhood may reach
    where the two sides meet (a rim), whose points fill the gap. Returns the
    marks and the heights of the two middles (n_rows, 2), above and below
    the plane (as positive numbers; infinite where there is no gap).
    ``reach`` is that neighbour's distance where the caller has it.
    """
    if reach is None:
        reach = _reach(np.sqrt(x * x + y * y + z * z))
    threshold = _GAP * reach
    near = z[:, :n_near]
    rows = np.zeros((z.shape[0], 1))
    other = np.zeros(z.shape, dtype=bool)
    middles = np.empty((z.shape[0], 2))
    for k, side in enumerate((1.0, -1.0)):
        height = side * near
        ordered = np.sort(np.where(height > 0, height, np.inf), axis=1)
        padded = np.concatenate([rows, ordered, rows + np.inf], axis=1)
        with np.errstate(invalid="ignore"):
            steps = np.diff(padded[:, :-1], axis=1)
        wide = np.isfinite(steps) & (steps > threshold)
        first = np.where(wide.any(axis=1), wide.argmax(axis=1), near.shape[1])[:, None]
        below = np.take_along_axis(padded, first, axis=1)
        above = np.take_along_axis(padded, first + 1, axis=1)
        with np.errstate(invalid="ignore"):
            middle = np.where(np.isfinite(above), 0.5 * (below + above), np.inf)
        other |= (side * z > 0) & (side * z >= middle)
        middles[:, k] = middle[:, 0]
    return other, middles


def _reach(distance):
    """The distance of each row's ``_GAP_NEIGHBOR``-th neighbour (its farthest,
    with fewer), as a column, from the neighbours' ``distance`` (n_rows, k)."""
    j = min(_GAP_NEIGHBOR, distance.shape[1]) - 1
    return np.partition(distance, j, axis=1)[:, j : j + 1]


def _steep_or_past_gap(x, y, z, n_near=None):
    """Neighbours that rise more than ``_STEEP`` times their distance in the tangent
    plane above it, or lie past a gap in height (see :func:`_other_sheet`, with
    ``n_near`` passed on); and the middles of the gaps."""
    reach = _reach(np.sqrt(x * x + y * y + z * z))
    other, middles = _other_sheet(x, y, z, n_near, reach)
    floor = _STEEP_FLOOR * reach
    return (np.abs(z) > _STEEP * np.maximum(np.hypot(x, y), floor)) | other, middles


def _off_surface(x, y, z, offsets, normals, stretched, n_near=None):
    """Neighbours that are not on the point's sheet of the surface.

    ``x, y, z`` are the neighbours' coordinates in the point's frame (z along
    its normal), ``offsets`` (n_rows, n_neighbors, 3) their offsets from it,
    ``normals`` their own normals and ``stretched`` the neighbours whose
    distance changes too much between the poses or that lie past a jump in
    distance (another piece). A neighbour is off the
    sheet if it rises more than ``_STEEP`` times its distance in the tangent
    plane (at least ``_STEEP_FLOOR`` times the point's 6th-neighbour
    distance) above the point's plane, or the point above its plane (a point
    across a thin gap or around a thin part), or if it is stretched; the gap
    in height of :func:`_other_sheet` is sought among the nearest ``n_near``.
    Returns the marks and the middles of the gaps (see :func:`_other_sheet`).
    """
    steep, middles = _steep_or_past_gap(x, y, z, n_near)
    across = np.abs(np.sum(offsets * normals, axis=2))
    squared = np.sum(offsets * offsets, axis=2)
    along2 = np.maximum(squared - across * across, 0.0)
    floor = _STEEP_FLOOR * _reach(np.sqrt(squared))
    off = steep | stretched | (across * across > _STEEP**2 * np.maximum(along2, floor**2))
    # A neighbourhood too curved for the tests (the tip of a thin part) keeps
    # what its own plane accepts, or else every neighbour.
    for fallback in (steep | stretched, np.zeros_like(off)):
        few = (x.shape[1] - off.sum(axis=1)) < _MIN_KEPT
        off[few] = fallback[few]
    return off, middles


def _height_fits(Q, neighbors, frames, centers=None):
    """Quadratic height functions over the sites' tangent planes.

    ``z = c0 + u x + v y + a x**2 + b x y + c y**2`` fitted (least squares)
    to the site and its nearest ``_FIT_NEIGHBORS`` neighbours on its sheet (see
    :func:`_off_surface`: not steep, not past a gap in height), in the units
    of ``Q``, then fitted again without the neighbours whose distance to the
    first fit is more than ``_TRIM`` times the median of those distances and
    more than ``_TRIM_FLOOR`` times the distance of the site's
    ``_GAP_NEIGHBOR``-th neighbour, where 8 or more are left. Across a
    contact or a thin part closer than the sheet tests resolve, the
    neighbours of the other sheet pull the first fit towards them and stand
    off it by more than the others: the second fit follows the site's own
    sheet, and the weights softened off it (see :func:`_on_fit`) tell the
    other sheet apart. Returns the coefficients (n_sites, 6), NaN where
    fewer than 8 neighbours are left for the fit; with ``centers``, those of
    these sites alone (``neighbors`` and ``frames`` then being theirs).
    """
    centers = np.arange(Q.shape[0]) if centers is None else centers
    fits = np.full((centers.size, 6), np.nan)
    for start in range(0, centers.size, _BLOCK):
        block = slice(start, start + _BLOCK)
        nb = neighbors[block]
        offsets = Q[nb] - Q[centers[block], None, :]
        f = frames[block]
        x = np.sum(offsets * f[:, None, :, 2], axis=2)
        y = np.sum(offsets * f[:, None, :, 1], axis=2)
        z = np.sum(offsets * f[:, None, :, 0], axis=2)
        use = ~_steep_or_past_gap(x, y, z)[0]
        use &= np.cumsum(use, axis=1) <= _FIT_NEIGHBORS
        coef = _fit_quadrics(x, y, z, use)
        off = np.abs(z - _height(coef[:, None, :], x, y))
        fitted = np.isfinite(coef[:, 0])
        median = np.full((x.shape[0], 1), np.inf)
        median[fitted] = np.nanmedian(np.where(use[fitted], off[fitted], np.nan), axis=1,
                                      keepdims=True)
        reach = _reach(np.sqrt(x * x + y * y + z * z))
        kept = use & ((off <= _TRIM * median) | (off <= _TRIM_FLOOR * reach))
        again = fitted & (kept.sum(axis=1) >= 8)
        coef[again] = _fit_quadrics(x[again], y[again], z[again], kept[again])
        fits[block] = coef
    return fits


def _turn_to_fits(Q, neighbors, frames, fits, centers, wider):
    """Turn, in place, the frames of the ``centers`` on a boundary to their height functions.

    A site is taken to be on a boundary where its ``wider`` neighbours (n_centers,
    m), more than bound its cell, leave an angle wider than ``_ONE_SIDED``
    around it in its plane (see :func:`_largest_gap`). Its frame is turned to
    the plane of its height function (see :func:`_fitted_frames`) and the
    height function fitted again over it, where that new function is level at
    the site to within ``_SETTLED`` degrees: on a smooth surface up to its
    boundary the turned plane is its own fit's. Where the surface folds over
    within the neighbourhood (the tip of a thin part) it is not, and the
    frame stays.
    """
    rows = centers[_largest_gap(Q[wider] - Q[centers, None], frames[centers]) > _ONE_SIDED]
    turned = _fitted_frames(frames[rows], fits[rows])
    again = _height_fits(Q, neighbors[rows], turned, centers=rows)
    settled = np.hypot(again[:, 1], again[:, 2]) <= np.tan(np.radians(_SETTLED))
    frames[rows[settled]], fits[rows[settled]] = turned[settled], again[settled]


def _fitted_frames(frames, fits):
    """The frames turned to the planes tangent to their height functions at the sites.

    At a site whose neighbourhood lies on one side of it (on the boundary of
    an open surface) the principal axes of its nearest neighbours tilt the
    plane where the surface curves: on the rim of a tube, towards the
    inside of the curve. The height function ``z = c0 + u x + v y + ...``
    (from :func:`_height_fits`) has its own tangent plane at the site,
    normal ``(-u, -v, 1)`` in the frame. Frames whose fit is undetermined
    or steeper than 45 degrees (``_STEEP``) are left as they are.
    """
    u, v = fits[:, 1], fits[:, 2]
    turn = np.isfinite(u) & np.isfinite(v) & (u * u + v * v <= _STEEP**2)
    out = frames.copy()
    f = frames[turn]
    normal = f[:, :, 0] - u[turn, None] * f[:, :, 2] - v[turn, None] * f[:, :, 1]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    # The largest axis of the plane, made orthogonal to the new normal, and the
    # third axis orthogonal to both: an orthonormal frame with the same layout.
    major = f[:, :, 2] - np.sum(f[:, :, 2] * normal, axis=1, keepdims=True) * normal
    major /= np.linalg.norm(major, axis=1, keepdims=True)
    middle = np.cross(normal, major)
    out[turn] = np.stack([normal, middle, major], axis=2)
    return out


def _fit_quadrics(x, y, z, use):
    """Least-squares ``z = c0 + u x + v y + a x**2 + b x y + c y**2`` through the
    origin (the site, at height 0) and the neighbours ``use`` of each row;
    NaN rows where fewer than 8 are used."""
    if x.shape[0] == 0:
        return np.zeros((0, 6))
    design = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=2) * use[:, :, None]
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
    return coef


def _height(coef, x, y, *, constant=True):
    """``c0 + u x + v y + a x**2 + b x y + c y**2`` of the height functions
    ``coef`` (their six coefficients along the last axis, the others broadcast
    against ``x`` and ``y``); without ``c0`` where not ``constant``."""
    c0, u, v, a, b, c = np.moveaxis(coef, -1, 0)
    start = c0 if constant else 0.0
    return start + u * x + v * y + a * x * x + b * x * y + c * y * y


def _frame_coordinates(Q, frames, rows, cols):
    """The offsets of neighbours ``cols`` from their sites ``rows``, and their
    coordinates in the sites' frames: ``(offsets, x, y, z)``, ``x`` and ``y``
    in the tangent plane, ``z`` along the normal."""
    offsets = Q[cols] - Q[rows]
    x, y, z = (np.sum(offsets * frames[rows, :, axis], axis=1) for axis in (2, 1, 0))
    return offsets, x, y, z


def _lift(coordinates, rows, fits):
    """How much more area each cell's fan of triangles has on the surface than in its plane.

    ``rows`` are the weight triplets' sites and ``coordinates`` their
    neighbours' (from :func:`_frame_coordinates`): the neighbours that bound
    each cell. Taken in order of angle around the site, consecutive ones
    (less than pi apart) form with it the triangles of its local Delaunay
    triangulation. Projected to the tangent plane they shrink where the
    surface curves away from the plane or the plane is tilted against the
    surface. The triangles are lifted to the site's height function ``fits``
    (from :func:`_height_fits`; where it is undetermined, to the points
    themselves), and the ratio of their areas there and in the plane, within
    ``[1, _MAX_LIFT]``, is returned for each site (1 without a triangle).
    The cell's mass and its weights are both multiplied by it: a function
    that varies only along a thin tube has the same energy and mass in the
    projected cells up to one factor, the shrinking across the tube, and
    lifting the mass alone would change its eigenvalue by that factor.
    """
    offsets, x, y, _ = coordinates
    angle = np.arctan2(y, x)
    order = np.lexsort((angle, rows))
    rows, offsets, x, y, angle = rows[order], offsets[order], x[order], y[order], angle[order]
    # The points at _REACH_OF_FAN of the way to the neighbours on the fitted
    # surface, relative to the site on it: the triangles' planes then turn
    # away from the tangent plane as much as the surface does on average over
    # the cell.
    x, y = _REACH_OF_FAN * x, _REACH_OF_FAN * y
    z = _height(fits[rows], x, y, constant=False)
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
    n_sites = fits.shape[0]
    planar = np.bincount(rows, weights=planar, minlength=n_sites)
    spatial = np.bincount(rows, weights=spatial, minlength=n_sites)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = spatial / planar
    return np.where((planar > 0) & np.isfinite(ratio), np.clip(ratio, 1.0, _MAX_LIFT), 1.0)


def _on_fit(coordinates, rows, fits, reach):
    """The share of each weight a neighbour keeps for its height off the site's fitted surface.

    ``rows`` are the weight triplets' sites, ``coordinates`` their
    neighbours' (from :func:`_frame_coordinates`), ``fits`` the sites'
    height functions (from :func:`_height_fits`) and ``reach`` (n_sites,)
    the distance of each site's ``_GAP_NEIGHBOR``-th neighbour. A neighbour
    at height ``r`` off its site's height function keeps ``1 - (r / d)**2``
    of its weight (none past ``|r| = d``), ``d`` the larger of its distance
    and the site's reach, and all of it where the fit is undetermined. On a
    smooth surface sampled finely ``r`` is the fit's error, which vanishes
    faster than the spacing, so the operator tends to the unsoftened one; a
    neighbour across a thin gap or a contact, which the tests of
    :func:`_off_surface` keep where the two sheets are closer than the
    spacing, stands off the surface by about the gap and loses most of its
    weight. Below the reach the fit resolves no angle (a neighbour nearly at
    the site is off the fit by the fit's error at the site, not by its own
    slope), hence the floor on ``d``.
    """
    offsets, x, y, z = coordinates
    off = z - _height(fits[rows], x, y)
    squared = np.maximum(np.sum(offsets * offsets, axis=1), reach[rows] ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        kept = 1.0 - off * off / squared
    return np.where(np.isfinite(kept), np.clip(kept, 0.0, 1.0), 1.0)
