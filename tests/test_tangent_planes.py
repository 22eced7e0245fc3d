"""Tests of the tangent planes, the neighbours on a point's sheet, the lift and the softening."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree
from test_knn import triangular_lattice

from skrpca import cotangent_laplacian, knn_laplacian
from skrpca._tangent_planes import (
    _fit_quadrics,
    _fitted_frames,
    _frame_coordinates,
    _height_fits,
    _on_fit,
    _steep_or_past_gap,
    _tangent_frames,
)


def test_tangent_plane_comes_from_the_nearest_neighbours():
    # A unit triangular lattice, flat within 1.6 of the centre in x and rising
    # steeply beyond. The centre's 10 nearest neighbours (its ring and four at
    # distance sqrt(3)) are flat, so its plane is z = 0 and its cell the regular
    # hexagon of area sqrt(3) / 2; the rising points among its 30 nearest would
    # tilt a plane fitted to all of them, and the projected hexagon would shrink.
    P = triangular_lattice(12)
    center = 6 * 12 + 6
    P[:, 2] = 3.0 * np.maximum(P[:, 0] - P[center, 0] - 1.6, 0.0)
    distance = np.linalg.norm(P - P[center], axis=1)
    assert np.sort(distance)[10] < 1.8 < np.sort(distance)[13]
    assert np.count_nonzero(P[np.argsort(distance)[:31], 2]) >= 3
    lap = knn_laplacian(P, n_neighbors=30)
    np.testing.assert_allclose(lap.mass[center], np.sqrt(3) / 2, rtol=1e-12)
    row = lap.stiffness[center].toarray().ravel()
    assert np.count_nonzero(row) == 7
    np.testing.assert_array_equal(np.flatnonzero(row < 0), np.flatnonzero(np.abs(distance - 1) < 1e-9))


def test_tube_sampled_in_rings_far_apart_keeps_its_plane():
    # Rings of 36 points on the unit cylinder, 1 apart: a point's 10 nearest
    # neighbours are all in its ring, whose plane is across the tube; its 30
    # nearest reach the rings beside it. The tangent plane is that of all 30,
    # along the tube, and each cell the rectangle between the bisectors:
    # sin(10 degrees) wide (the projected ring neighbours) and 1 high, and
    # lifted to the cylinder its area is that of the strip between the
    # bisectors there: 2 pi / 36 wide and 1 high (up to the quadratic fitted
    # to the ring).
    n_around, n_rings = 36, 12
    angle = 2 * np.pi * np.arange(n_around) / n_around
    P = np.array([[np.cos(t), np.sin(t), float(r)] for r in range(n_rings) for t in angle])
    near = np.argsort(np.linalg.norm(P - P[5 * n_around], axis=1))
    assert np.all(P[near[:11], 2] == 5.0) and np.any(P[near[:31], 2] != 5.0)
    lap = knn_laplacian(P)
    assert lap.n_connected_components == 1
    inner = lap.mass.reshape(n_rings, n_around)[3:-3]
    np.testing.assert_allclose(inner, 2 * np.pi / n_around, rtol=2e-3)


def test_thin_double_sheet_ignores_the_point_across():
    # Two grids 1e-4 apart: each point's twin projects onto the point itself.
    g = np.arange(8.0)
    grid = np.array([[x, y, 0.0] for x in g for y in g])
    P = np.vstack([grid, grid + [0, 0, 1e-4]])
    lap = knn_laplacian(P, n_neighbors=16)
    assert np.all(np.isfinite(lap.stiffness.data)) and np.all(lap.mass > 0)
    center = 3 * 8 + 3
    np.testing.assert_allclose(lap.mass[center], 1.0, rtol=1e-9)


def test_cell_area_is_lifted_by_its_fan_of_triangles():
    # A unit grid on the parabolic cylinder z = 0.4 x**2. At the apex the
    # tangent plane is z = 0 (by symmetry), the projected cell is the unit
    # square and the fitted height function is the surface itself. Its four
    # fan triangles, from the apex to the points of the surface over
    # s (+-1, 0) and s (0, +-1) with s = 0.74, have area s**2 sqrt(1 + (0.4
    # s)**2) / 2 each against s**2 / 2 in the plane: the mass is the square
    # times sqrt(1 + (0.4 s)**2).
    g = np.arange(-3.0, 4.0)
    P = np.array([[x, y, 0.4 * x * x] for x in g for y in g])
    apex = int(np.flatnonzero((P[:, 0] == 0) & (P[:, 1] == 0))[0])
    lap = knn_laplacian(P, n_neighbors=8)
    lift = np.sqrt(1 + (0.4 * 0.74) ** 2)
    np.testing.assert_allclose(lap.mass[apex], lift, rtol=1e-6)


def test_weights_keep_one_less_their_squared_height_off_the_fit_over_their_distance():
    # Site 0 with the plane z = 0 as its frame (normal first, then the two
    # tangent axes) and neighbours at heights r and distances d: each keeps
    # 1 - (r / d)**2 of its weight, worked out by hand.
    Q = np.array([[0.0, 0, 0], [1, 0, 0.5], [0, 2, 0], [1, 1, 3], [0, 1, 2]])
    frames = np.tile(np.array([[0.0, 0, 1], [0, 1, 0], [1, 0, 0]]).T, (5, 1, 1))
    rows, cols = np.zeros(4, dtype=int), np.arange(1, 5)
    flat, reach = np.zeros((5, 6)), np.zeros(5)
    coordinates = _frame_coordinates(Q, frames, rows, cols)
    np.testing.assert_allclose(_on_fit(coordinates, rows, flat, reach),
                               [1 - 0.25 / 1.25, 1.0, 1 - 9 / 11, 1 - 4 / 5])
    # Over the fitted surface z = 0.5 x (coefficient u) the first one is on
    # it; over z = 0.5 (the constant c0) the second is 0.5 off at distance 2.
    fit = flat.copy()
    fit[0, 1] = 0.5
    assert _on_fit(coordinates, rows, fit, reach)[0] == 1.0
    fit[0, :2] = [0.5, 0.0]
    assert _on_fit(coordinates, rows, fit, reach)[1] == 1 - 0.25 / 4
    # Over z = 3 x the first is 2.5 off at a distance of sqrt(1.25): none kept.
    fit[0, :2] = [0.0, 3.0]
    assert _on_fit(coordinates, rows, fit, reach)[0] == 0.0
    # Below the site's reach the reach stands for the distance.
    reach[0] = 2.5
    np.testing.assert_allclose(_on_fit(coordinates, rows, flat, reach),
                               [1 - 0.25 / 6.25, 1.0, 1 - 9 / 11, 1 - 4 / 6.25])
    # An undetermined fit keeps every weight.
    undetermined = np.full((5, 6), np.nan)
    np.testing.assert_array_equal(_on_fit(coordinates, rows, undetermined, reach), 1.0)


def test_height_fit_follows_the_sites_own_sheet_at_a_close_contact():
    # The plane z = 0 on a unit grid and, 0.35 above it, two points of another
    # sheet beside the site at the origin: neither steep nor past a gap (0.35 is
    # below 0.4 times the 6th neighbour's distance, 1), so the sheet tests keep
    # them and they pull a least-squares fit up, to 0.26 below them. The fitted
    # height function is that of the site's own sheet, z = 0, as numpy's lstsq
    # gives it from the grid alone.
    g = np.arange(-3.0, 4.0)
    grid = np.array([[x, y, 0.0] for x in g for y in g])
    other = np.array([[-0.5, 0.5, 0.35], [0.5, 0.5, 0.35]])
    P = np.vstack([grid, other])
    site = int(np.flatnonzero(np.all(grid == 0, axis=1))[0])
    neighbors = cKDTree(P).query(P, 21)[1][:, 1:]
    frames = np.tile(np.array([[0.0, 0, 1], [0, 1, 0], [1, 0, 0]]).T, (len(P), 1, 1))
    offsets = P[neighbors[site]] - P[site]
    x, y, z = offsets[:, 0], offsets[:, 1], offsets[:, 2]
    assert np.count_nonzero(z > 0) == 2  # the other sheet is among the 20
    use = ~_steep_or_past_gap(x[None], y[None], z[None])[0]
    assert use.all()  # and the sheet tests keep it
    first = _fit_quadrics(x[None], y[None], z[None], use)[0]
    assert first[0] > 0.01  # pulled up by it
    own = z == 0
    design = np.column_stack([np.ones(own.sum()), x[own], y[own], x[own] ** 2,
                              x[own] * y[own], y[own] ** 2])
    expected = np.linalg.lstsq(design, z[own], rcond=None)[0]
    np.testing.assert_allclose(_height_fits(P, neighbors, frames)[site], expected, atol=1e-12)


def test_weights_on_a_quadric_are_not_softened():
    # At the apex of the parabolic cylinder z = 0.4 x**2 the tangent plane is
    # z = 0 and the fitted height function is the surface itself: every
    # neighbour lies on it and keeps its whole weight.
    g = np.arange(-3.0, 4.0)
    P = np.array([[x, y, 0.4 * x * x] for x in g for y in g])
    apex = int(np.flatnonzero((P[:, 0] == 0) & (P[:, 1] == 0))[0])
    neighbors = cKDTree(P).query(P, 21)[1][:, 1:]
    frames = _tangent_frames(P, neighbors)
    fits = _height_fits(P, neighbors, frames)
    cols = neighbors[apex]
    sites = np.full(cols.size, apex)
    reach = np.linalg.norm(P[neighbors[:, 5]] - P, axis=1)
    kept = _on_fit(_frame_coordinates(P, frames, sites, cols), sites, fits, reach)
    np.testing.assert_allclose(kept, 1.0, atol=1e-12)


def random_torus(n_points, tube, ring=2.0, seed=0):
    """Uniform random points of a torus (by rejection on the area element)."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 2 * np.pi, (2, 4 * n_points))
    keep = rng.uniform(0, 1, 4 * n_points) < (ring + tube * np.cos(v)) / (ring + tube)
    u, v = u[keep][:n_points], v[keep][:n_points]
    return np.c_[(ring + tube * np.cos(v)) * np.cos(u), (ring + tube * np.cos(v)) * np.sin(u),
                 tube * np.sin(v)]


@pytest.mark.parametrize("n_points, tube", [(3000, 0.1), (6000, 0.1), (3000, 0.05)])
def test_thin_torus_keeps_its_area(n_points, tube):
    # Ring radius 2. Tube radius 0.1: about 12 (3000 points) and 17 (6000)
    # points around the tube, whose curvature turns the cells away from their
    # tangent planes by up to about 30 degrees. Tube radius 0.05 by 3000
    # points: the radius is 1.4 times the mean spacing (0.036), about 9
    # points around.
    P = random_torus(n_points, tube=tube)
    lap = knn_laplacian(P)
    area = 4 * np.pi**2 * 2.0 * tube
    assert abs(lap.mass.sum() / area - 1) < 0.02


def test_thin_torus_keeps_the_eigenvalues_along_its_ring():
    # On a torus of ring radius R and tube radius r, cos(n u) along the ring
    # has the Rayleigh quotient n**2 / (R sqrt(R**2 - r**2)) (the integral of
    # n**2 / (R + r cos v)**2 over the area element (R + r cos v) r du dv,
    # over the area), within r**2 / R**2 of the eigenvalue. The projection to
    # the tangent planes shrinks the energy and the mass of such a function
    # alike, and the lift restores both: lifting the mass alone would lower
    # these eigenvalues by the shrinking across the tube (about 7% here).
    ring, tube = 2.0, 0.1
    P = random_torus(3000, tube=tube, ring=ring)
    lap = knn_laplacian(P)
    values = np.sort(eigsh(lap.stiffness.tocsc(), 5, M=sp.diags(lap.mass).tocsc(),
                           sigma=-1e-8)[0])[1:]
    bound = np.array([1, 1, 4, 4]) / (ring * np.sqrt(ring**2 - tube**2))
    np.testing.assert_allclose(values, bound, rtol=0.03)



def closed_slab(n_points, seed, spacings=1.0):
    """Uniform random points on the whole surface of the box [0, 1]^2 x [0, h].

    ``h`` is ``spacings`` times the mean spacing of ``n_points`` points on the
    two unit faces, ``sqrt(2 / n_points)``; the sides get points in
    proportion to their area. Returns the points, the face of each (0
    bottom, 1 top, 2-5 the sides), ``h`` and the surface's area.
    """
    rng = np.random.default_rng(seed)
    h = spacings * np.sqrt(2.0 / n_points)
    area = 2.0 + 4.0 * h
    m = int(round(n_points * area / 2.0))
    face = rng.choice(6, m, p=np.array([1.0, 1.0, h, h, h, h]) / area)
    u, v = rng.uniform(0, 1, (2, m))
    zero, one = np.zeros(m), np.ones(m)
    on_face = [np.c_[u, v, zero], np.c_[u, v, h * one], np.c_[u, zero, h * v],
               np.c_[u, one, h * v], np.c_[zero, u, h * v], np.c_[one, u, h * v]]
    P = np.choose(face[:, None], on_face)
    return P, face, h, area


def slab_operator_with_faces_apart(P, face, h, allowed=0):
    """The operator of a closed slab's points, checked to join at most ``allowed``
    pairs of points of different faces more than 3 spacings from the rims; and
    each point's distance from the rims."""
    lap = knn_laplacian(P)
    W = sp.triu(lap.stiffness, 1).tocoo()
    rim = np.min(np.minimum(P[:, :2], 1 - P[:, :2]), axis=1)
    inner = (face < 2) & (rim > 3 * h)
    joined = inner[W.row] & inner[W.col] & (face[W.row] != face[W.col])
    assert np.count_nonzero(joined) <= allowed
    return lap, rim


@pytest.mark.parametrize("seed", [0, 1])
def test_closed_slab_one_spacing_thick_keeps_its_faces_apart(seed):
    # Half of a point's nearest neighbours are on the other face, one
    # spacing away: their principal plane is tilted (by 19 degrees at the
    # median), and over it the other face is neither steep nor past a gap in
    # height. Away from the rims no edge may join the two faces, and the
    # cells of each face cover it once: the masses of the points more than
    # 5 spacings from the rims sum to the area of that part of both faces.
    P, face, h, area = closed_slab(3000, seed)
    lap, rim = slab_operator_with_faces_apart(P, face, h)
    deep = (face < 2) & (rim > 5 * h)
    np.testing.assert_allclose(lap.mass[deep].sum(), 2 * (1 - 10 * h) ** 2, rtol=0.02)


@pytest.mark.parametrize("seed", [7, 8])
@pytest.mark.parametrize("spacings", [2.0, 2.6])
def test_plates_two_or_three_spacings_thick_keep_their_faces_apart(spacings, seed):
    # A third of a point's 30 neighbours are on the other face, which tilted the
    # plane of all of them by more than 45 degrees from that of the nearest 10 (all
    # on the point's face): taken for a ring of a tube, it joined the faces (152
    # edges at 2 spacings), and only 79% to 87% of the cells away from the rims
    # were within 5% of their planar Voronoi cells (from 0.003 to 8.3 times them).
    # A point whose nearest 10 all lie to one side of it (as on a ring) still takes
    # the plane of all: a few pairs across.
    from test_knn import voronoi_areas_in_the_unit_square

    P, face, h, area = closed_slab(5000, seed, spacings)
    lap, rim = slab_operator_with_faces_apart(P, face, h, allowed=5)
    top = face == 1
    ratio = lap.mass[top] / voronoi_areas_in_the_unit_square(P[top, :2])
    deep = rim[top] > 0.15
    assert np.mean(np.abs(ratio[deep] - 1) < 0.05) > 0.97


def test_an_open_tube_scanned_in_rings_stays_one_piece():
    # 40 rings of 16 points, 5 in-ring spacings apart: the nearest 10 of a point
    # lie along its ring, an arc to one side of it at the two end rings, whose
    # neighbourhood reaches past that plane on one side only (like a plate's). The
    # plane of all neighbours keeps the end rings joined to the next.
    radius, per_ring, n_rings = 0.1, 16, 40
    spacing = 2 * np.pi * radius / per_ring
    angle = np.linspace(0, 2 * np.pi, per_ring, endpoint=False)
    P = np.concatenate([np.c_[radius * np.cos(angle), radius * np.sin(angle),
                              np.full(per_ring, 5 * spacing * i)] for i in range(n_rings)])
    lap = knn_laplacian(P)
    assert sp.csgraph.connected_components(lap.stiffness, directed=False)[0] == 1
    length = 5 * spacing * (n_rings - 1)
    first = np.sort(eigsh(lap.stiffness.tocsc(), 2, M=sp.diags(lap.mass).tocsc(),
                          sigma=-1e-6)[0])[1]
    np.testing.assert_allclose(first, (np.pi / length) ** 2, rtol=0.03)


def open_tube(n_around, n_rings, radius=1.0, length=2.0):
    """A tube sampled in rings, with its cotangent mesh: points and faces."""
    angle = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    height = np.linspace(0, length, n_rings)
    A, H = np.meshgrid(angle, height, indexing="ij")
    P = np.column_stack([radius * np.cos(A.ravel()), radius * np.sin(A.ravel()), H.ravel()])
    index = np.arange(n_around * n_rings).reshape(n_around, n_rings)
    a, b = index[:, :-1], np.roll(index, -1, axis=0)[:, :-1]
    c, d = np.roll(index, -1, axis=0)[:, 1:], index[:, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return P, faces


@pytest.mark.parametrize("n_around, n_rings", [(30, 15), (30, 30)])
def test_rims_of_an_open_tube_get_half_cells(n_around, n_rings):
    # On the rim of a tube the nearest neighbours lie on one side, and their plane
    # tilts towards the inside of the curve (by 8.6 degrees at 30 x 15): the hull
    # of the projected neighbourhood then reaches past the rim, and the rim's cells
    # came out 2.3 to 2.9 times the mesh's half cells, the first eigenvalue along
    # the tube 23% low (30 x 15). In the plane of the height function the rim's
    # cells are the half cells and the spectrum that of the tube,
    # k**2 / r**2 + (pi n / h)**2, as the mesh's is.
    P, faces = open_tube(n_around, n_rings)
    mesh = cotangent_laplacian((P, faces))
    lap = knn_laplacian(P)
    rim = (P[:, 2] == 0) | (P[:, 2] == 2)
    np.testing.assert_allclose(lap.mass[rim] / mesh.mass[rim], 1.0, atol=0.2)
    np.testing.assert_allclose(lap.mass.sum(), mesh.mass.sum(), rtol=0.005)
    # k around (twice for k > 0: cos and sin), n along.
    exact = np.sort([k**2 + (np.pi * n / 2) ** 2 for k in range(4) for n in range(4)
                     for _ in range(1 if k == 0 else 2)])[:8]
    np.testing.assert_allclose(lap.eigenbasis(8)[0][1:], exact[1:], rtol=0.02)


def test_fitted_frames_are_tangent_to_the_height_function():
    # A frame 10 degrees off the plane z = 0.2 x + 0.1 y (in world coordinates),
    # with the height function of that plane in the frame's coordinates: the
    # turned frame's normal is the plane's, and it is orthonormal.
    normal = np.array([-0.2, -0.1, 1.0]) / np.linalg.norm([-0.2, -0.1, 1.0])
    tilt = np.radians(10)
    rotation = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)],
                         [0, np.sin(tilt), np.cos(tilt)]])
    major = np.cross([0.0, 1.0, 0.0], normal)
    major /= np.linalg.norm(major)
    true = np.column_stack([normal, np.cross(normal, major), major])
    frame = rotation @ true
    offsets = np.random.default_rng(0).uniform(-1, 1, (40, 2)) @ true[:, [2, 1]].T
    x, y, z = (offsets @ frame[:, axis] for axis in (2, 1, 0))
    coef = _fit_quadrics(x[None], y[None], z[None], np.ones((1, 40), dtype=bool))
    turned = _fitted_frames(frame[None], coef)[0]
    np.testing.assert_allclose(turned.T @ turned, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(abs(turned[:, 0] @ normal), 1.0, atol=1e-12)
    # A height function steeper than 45 degrees leaves the frame as it is.
    steep = coef.copy()
    steep[0, 1] = 1.5
    np.testing.assert_array_equal(_fitted_frames(frame[None], steep)[0], frame)
