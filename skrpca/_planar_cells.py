"""Voronoi cells of points among their neighbours in a plane, all points at once."""

import numpy as np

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

# A regrown cell (see _GROWTH) that reaches past its _REACH-th neighbour is
# clipped to the hull of its nearest n_neighbors neighbours, not of all: the
# hull of all reaches across the holes of an open surface. (A cell on the
# straight side of an open cloud reaches about as far as its 3rd neighbour.)
_REACH = 8

# Unless the cell is bounded there by a neighbour whose spacing (the distance to
# its 6th neighbour) is _SPARSER times the point's, and reaches no farther than
# _DENSITY times that spacing: then the cloud is sparser there, not open. (On
# the shipped horses with the front half sampled 10 times as densely as the
# back, the masses summed to 0.968 and 0.975 of the area without this, 0.976
# and 0.981 with it (as measured then); random subsets, whose spacings change
# less, are as before.)
_SPARSER = 2.0
_DENSITY = 2.0

# The triangle of a regrown cell's point with two neighbours that bound the cell
# in turn spans a hole where its circumcircle is more than this times the largest
# spacing of the three (the distance of each to its 6th neighbour) in radius, and
# the cloud surrounds it (see _hole_chords). In a uniform random sampling a disc
# of twice the distance to the 6th neighbour holds about 24 points: empty, it does
# not occur.
_HOLE = 2.0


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


def _local_voronoi(x, y, neighbors, first=0, ignored=None, n_near=None, spacing=None,
                   holes=None):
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
    of the nearest ``n_near`` instead, unless ``spacing`` (the spacing of
    every site, the exponents of the rows' scaling and the rows' own
    spacings) shows a sparser part there (see ``_SPARSER``); with
    ``spacing``, the part of such a cell that spans a hole is cut (see
    :func:`_hole_chords`) where ``holes(rows, vx, vy, band)`` says that the
    disc centred at ``(vx, vy)`` (in the plane of each row) through the
    origin is empty and that the cloud within ``band`` of the plane surrounds
    it. Neighbours marked ``ignored`` bound no cell.
    ``first`` is the point index of row 0, or of every row, for messages.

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
        holes = holes if n_near is not None and spacing is not None else None
        cells = _hull_clipped_cells(x[redo], y[redo], neighbors[redo], usable[redo],
                                    squared[redo], radius2[redo], first[redo], None,
                                    corners=holes is not None)
        area, rows, cols, weight, clipped = _replace_rows(
            (area, rows, cols, weight, clipped), redo, cells[:6])
        # (rows, hull size, corners) of the cells as they are now.
        built = [(redo, None, cells[6] if holes is not None else None)]
        if n_near is not None:
            # A clipped cell reaching past the _REACH-th neighbour reaches into
            # a hole that the hull spans: it is clipped to the hull of the
            # nearest n_near neighbours instead. The margin keeps a cell whose
            # vertex is that neighbour (a hull vertex) from flipping on rounding.
            beyond = cells[4] > (1 + 1e-6) * squared[redo, min(_REACH, n_near) - 1]
            if spacing is not None:
                # Unless a neighbour that bounds it is _SPARSER times as far from its
                # own neighbours as the point, and the cell within _DENSITY times
                # that: a change of density, not a hole.
                sites, exponent, own = spacing
                bound = np.zeros(redo.size)
                np.maximum.at(bound, cells[1], sites[cells[2]])
                sparser = bound > _SPARSER * own[redo]
                reach = np.ldexp(_DENSITY * bound, -exponent[redo])
                beyond &= ~sparser | (cells[4] > reach * reach)
            far = redo[beyond]
            if far.size:
                cells = _hull_clipped_cells(x[far], y[far], neighbors[far], usable[far],
                                            squared[far], radius2[far], first[far],
                                            n_near, corners=holes is not None)
                area, rows, cols, weight, clipped = _replace_rows(
                    (area, rows, cols, weight, clipped), far, cells[:6])
                built = [(redo[~beyond], None, _corners_of(built[0][2], ~beyond)),
                         (far, n_near, cells[6] if holes is not None else None)]
        if holes is not None:
            for group, n_hull, group_corners in built:
                chords = _hole_chords(x, y, neighbors, group, group_corners, spacing, usable,
                                      holes)
                if chords is None:
                    continue
                cut, extra = chords
                cells = _hull_clipped_cells(x[cut], y[cut], neighbors[cut], usable[cut],
                                            squared[cut], radius2[cut], first[cut], n_hull,
                                            extra=extra)
                area, rows, cols, weight, clipped = _replace_rows(
                    (area, rows, cols, weight, clipped), cut, cells)
    return area, rows, cols, weight, clipped


def _corners_of(corners, keep):
    """The ``corners`` (of :func:`_cells_from_half_planes`) of the rows ``keep`` (a mask),
    their rows numbered among those kept."""
    if corners is None:
        return None
    row, *rest = corners
    chosen = keep[row]
    return ((np.cumsum(keep) - 1)[row[chosen]], *(a[chosen] for a in rest))


def _hole_chords(x, y, neighbors, group, corners, spacing, usable, surrounded):
    """The half-planes that cut the parts of the cells of ``group`` spanning a hole.

    Two neighbours ``q_a`` and ``q_b`` whose cell edges follow each other
    around a cell (less than a half turn apart) form with the point a
    triangle of its local Delaunay triangulation; its circumcentre is the
    cell's vertex between them, unless the hull cuts the cell first. Farther
    from the point than ``_HOLE`` times the largest spacing of the three,
    the triangle spans an empty disc that no sampling of the surface leaves:
    a hole of an open surface, reaching inside the hull of the neighbourhood
    where its rim curves (an annulus' inner rim). A mesh through the points
    has no such triangle; the cell is cut along the line through the
    midpoints of ``q_a`` and ``q_b``, where the cell edges towards them then
    end, as a mesh's boundary edges get half a cell edge. The disc must be
    empty and surrounded by the cloud within ``_HOLE`` spacings of the row's
    plane (``surrounded(rows, vx, vy, band)``, see :func:`_local_voronoi`):
    on a boundary that is straight but for the sampling, a sliver's disc
    reaches out of the cloud; a triangle of neighbours that bound the cell
    only with hull edges between them need not be Delaunay, and its disc
    may hold points. Only cells whose
    neighbours are all ``usable`` (none ignored as off the point's sheet)
    are cut.

    Returns the rows of ``x`` to cut and their half-planes ``(nx, ny, h,
    kept)``, or None where no cell spans a hole.
    """
    if corners is None or not corners[0].size:
        return None
    row, vx, vy, a, b = corners
    sites, exponent, own = spacing
    rows = group[row]
    # Only on a single sheet: where neighbours were ignored (the other side of a thin
    # part, a contact) the gaps they leave in the plane are no holes.
    single = usable[rows].all(axis=1)
    vx, vy, a, b, rows = (v[single] for v in (vx, vy, a, b, rows))
    largest = np.maximum(own[rows], np.maximum(sites[neighbors[rows, a]],
                                               sites[neighbors[rows, b]]))
    largest = np.ldexp(largest, -exponent[rows])
    spans = vx * vx + vy * vy > (_HOLE * largest) ** 2
    rows, a, b, largest = rows[spans], a[spans], b[spans], largest[spans]
    # The line through q_a / 2 and q_b / 2, its normal pointing away from the point:
    # q_b is less than a half turn from q_a, so h = det(q_a, q_b) / 4 > 0.
    ax, ay, bx, by = 0.5 * x[rows, a], 0.5 * y[rows, a], 0.5 * x[rows, b], 0.5 * y[rows, b]
    nx, ny = by - ay, ax - bx
    h = nx * ax + ny * ay
    # ... where points of the cloud surround the disc: a hole, not the outside of a
    # boundary that is straight but for the sampling (a sliver whose disc reaches
    # out of the cloud).
    hole = (surrounded(rows, vx[spans], vy[spans], _HOLE * largest) if rows.size
            else np.zeros(0, dtype=bool))
    if not hole.any():
        return None
    rows, nx, ny, h = rows[hole], nx[hole], ny[hole], h[hole]
    # One row per cell to cut, its half-planes side by side.
    cut, slot = np.unique(rows, return_inverse=True)
    order = np.argsort(slot, kind="stable")
    position = np.empty(rows.size, dtype=np.intp)
    position[order] = np.arange(rows.size) - np.searchsorted(slot[order], slot[order])
    width = int(position.max()) + 1
    planes = [np.zeros((cut.size, width)) for _ in range(3)]
    kept = np.zeros((cut.size, width), dtype=bool)
    for plane, value in zip(planes, (nx, ny, h)):
        plane[slot, position] = value
    kept[slot, position] = True
    return cut, (*planes, kept)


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


def _hull_clipped_cells(x, y, neighbors, usable, squared, radius2, first, n_hull, extra=None,
                        corners=False):
    """The cells of :func:`_local_voronoi` clipped to the hull of the first ``n_hull`` neighbours.

    ``extra`` are more half-planes ``(nx, ny, h, kept)`` (n_rows, m) that
    bound the cells as the hull's edges do. Returns the areas, the weight
    triplets (rows numbered from 0), the squared distance of the farthest
    cell vertex from the origin, the rows whose cell has an edge on the hull
    (or on one of ``extra``) and, with ``corners``, the vertices of
    :func:`_cells_from_half_planes`.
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
    if extra is not None:
        # The point the duals are taken around stays inside the extra half-planes,
        # at most halfway to each (the origin is inside them): moved across one, the
        # cell would lose its hull and be left to the square.
        ex, ey, eh, ekept = extra
        rise = ex * gx[:, None] + ey * gy[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where(ekept & (rise > 0), 0.5 * eh / rise, np.inf)
        towards = np.minimum(towards, np.min(limit, axis=1, initial=np.inf))
        hx, hy, hh, in_hull = (np.concatenate([a, b], axis=1)
                               for a, b in zip((hx, hy, hh, in_hull), extra))
    return _cells_from_half_planes(
        x, y, neighbors, usable, squared, radius2, (hx, hy, hh, in_hull),
        (towards * gx)[:, None], (towards * gy)[:, None], first, clipped=True,
        corners=corners,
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
                            clipped=False, corners=False):
    """The cells of :func:`_local_voronoi`, with the hull half-planes given.

    ``hull`` is ``(hx, hy, hh, in_hull)``, the half-planes ``hx * zx + hy *
    zy <= hh`` where ``in_hull``; ``(cx, cy)`` (n_rows, 1) the points the
    duals are taken around. Returns the areas, the weight triplets, the
    squared distance of the farthest cell vertex from the origin and, with
    ``clipped``, the rows whose cell has an edge on the hull; with
    ``corners``, also the pairs of neighbours whose cell edges follow each
    other around the cell (with hull edges between them or not) less than a
    half turn apart: their rows, the circumcentres of their triangles with
    the origin and their columns.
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
    column = np.broadcast_to(np.arange(label.shape[1]), label.shape)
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
    ax, ay, label, inverse_distance, column = _sort_by_angle(
        scale * nx, scale * ny, kept, (label, inverse_distance, column)
    )
    count = kept.sum(axis=1)
    arrays = (ax, ay, label, inverse_distance, column)
    arrays, count = _prune(arrays, count, _same_ray)
    (ax, ay, label, inverse_distance, column), count = _prune(arrays, count, _not_convex)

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
    out = (area, rows, label[shared], weight, reach2)
    if clipped:
        out += (np.any(valid & (label == -1), axis=1),)
    if corners:
        out += (_consecutive_neighbours(x, y, column, valid & (column < n_neighbors)),)
    return out


def _consecutive_neighbours(x, y, column, bounding):
    """The pairs of :func:`_cells_from_half_planes`' ``corners``.

    ``column`` (n_rows, width) are the columns of the half-planes of each
    cell in order around it and ``bounding`` those of neighbours.
    """
    (column,), count = _compact((column,), bounding)
    following = _shift(column, count, 1)
    pair = (np.arange(column.shape[1]) < count[:, None]) & (count[:, None] > 1)
    rows = np.nonzero(pair)[0]
    a, b = column[pair], following[pair]
    ax, ay, bx, by = x[rows, a], y[rows, a], x[rows, b], y[rows, b]
    det = ax * by - ay * bx
    # Less than a half turn from a to b: their triangle with the origin is on the
    # side of the cell between them (on a straight or convex boundary it is not).
    turn = det > 0
    rows, a, b, ax, ay, bx, by, det = (v[turn] for v in (rows, a, b, ax, ay, bx, by, det))
    # The point equidistant from the origin, q_a and q_b: 2 q . v = |q|^2 for both.
    ha, hb = 0.5 * (ax * ax + ay * ay), 0.5 * (bx * bx + by * by)
    return rows, (ha * by - hb * ay) / det, (ax * hb - bx * ha) / det, a, b

