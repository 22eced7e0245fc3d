"""Tests of the planar Voronoi cells against Delaunay/Voronoi (qhull) and cells by hand."""

import numpy as np
import pytest
from scipy.spatial import Delaunay, Voronoi
from test_knn import random_rotation, square_grid, triangular_lattice

from skrpca import cotangent_laplacian, knn_laplacian


def polygon_area(vertices):
    x, y = vertices.T
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_planar_cloud_matches_delaunay_and_voronoi():
    """Away from the boundary the weights are the Delaunay cotangent weights and the
    masses the Voronoi cell areas, both computed independently by qhull."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 1, size=(1500, 2))
    # Rotate the plane so that the tangent estimate has work to do.
    rotation = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    P = np.column_stack([xy, np.zeros(len(xy))]) @ rotation.T
    lap = knn_laplacian(P)

    interior = np.all((xy > 0.2) & (xy < 0.8), axis=1)
    delaunay = cotangent_laplacian(
        (np.column_stack([xy, np.zeros(len(xy))]), Delaunay(xy).simplices)
    )
    rows = np.flatnonzero(interior)
    W, reference = lap.stiffness[rows].toarray(), delaunay.stiffness[rows].toarray()
    np.testing.assert_allclose(W, reference, rtol=1e-9, atol=1e-9 * np.abs(reference).max())

    voronoi = Voronoi(xy)
    areas = [polygon_area(voronoi.vertices[voronoi.regions[voronoi.point_region[i]]]) for i in rows]
    np.testing.assert_allclose(lap.mass[rows], areas, rtol=1e-9)


@pytest.mark.parametrize("n_neighbors", [8, 18, 60])
def test_triangular_lattice_by_hand(n_neighbors):
    # Unit triangular lattice: the cell is a regular hexagon of side 1 / sqrt(3)
    # and area sqrt(3) / 2, and w = (1 / sqrt(3)) / 1 = cot(60 degrees) per neighbour.
    # The points at distance 2 lie behind the nearest ones, in the same directions.
    P = triangular_lattice(12)
    lap = knn_laplacian(P, n_neighbors=n_neighbors)
    center = 6 * 12 + 6
    row = lap.stiffness[center].toarray().ravel()
    assert np.count_nonzero(row) == 7
    np.testing.assert_allclose(row[center], 6 / np.sqrt(3), rtol=1e-12)
    np.testing.assert_allclose(np.sort(row[row < 0]), -1 / np.sqrt(3), rtol=1e-12)
    np.testing.assert_allclose(lap.mass[center], np.sqrt(3) / 2, rtol=1e-12)


@pytest.mark.parametrize("n_neighbors", [8, 30, 60])
@pytest.mark.parametrize("rotated", [False, True])
def test_square_grid_gives_the_five_point_stencil(n_neighbors, rotated):
    # Unit square grid: the cell of a point off the boundary is the unit square.
    # Each axis neighbour shares a side of length 1 at distance 1, so w = 1
    # (= (cot 45 + cot 45) / 2); the bisector of a diagonal neighbour only
    # touches a corner, so w = 0 (= cot 90); points farther along a grid line
    # are behind the nearest one. In the plane z = 0 the estimated tangent axes
    # are arbitrary, since the neighbourhood's covariance is isotropic there.
    n = 12
    P = square_grid(n)
    if rotated:
        P = P @ random_rotation(10).T + [3.0, -2.0, 5.0]
    lap = knn_laplacian(P, n_neighbors=n_neighbors)

    inner = [x + n * y for y in range(1, n - 1) for x in range(1, n - 1)]
    expected = np.zeros((len(inner), n * n))
    for row, k in enumerate(inner):
        expected[row, k] = 4.0
        expected[row, [k - 1, k + 1, k - n, k + n]] = -1.0
    W = lap.stiffness[inner].toarray()
    np.testing.assert_allclose(W, expected, rtol=0, atol=1e-12)
    # The diagonal neighbours get no entry at all, not one of rounding size.
    assert np.array_equal(W != 0, expected != 0)
    np.testing.assert_allclose(lap.mass[inner], 1.0, rtol=1e-12)


def keep_all(ax, ay, count):
    """A removal rule that removes nothing."""
    return np.zeros(ax.shape, dtype=bool), np.arange(ax.shape[1]) < count[:, None]


def test_cells_that_come_out_degenerate_raise(monkeypatch):
    # Not reachable from knn_laplacian (the pruning passes prevent both), but
    # the cell builder refuses rather than returning NaN or a wrong area.
    import skrpca._planar_cells as cells

    neighbors = np.arange(5)[None]
    with monkeypatch.context() as patch:
        patch.setattr(cells, "_same_ray", keep_all)  # two neighbours at one place stay
        with pytest.raises(ValueError, match="point 0: two consecutive half-planes .* parallel"):
            cells._local_voronoi(np.array([[1.0, 1, 0, -1, 0]]), np.array([[0.0, 0, 1, 0, -1]]),
                               neighbors)
    with monkeypatch.context() as patch:
        patch.setattr(cells, "_not_convex", keep_all)  # a half-plane that does not bound it stays
        with pytest.raises(ValueError, match="point 7: its area .* not a finite positive"):
            cells._local_voronoi(np.array([[1.0, 0, -1, 0, 0.5]]), np.array([[0.0, 1, 0, -1, 0.5]]),
                               neighbors, first=7)


def test_a_point_whose_neighbours_all_project_onto_it_raises():
    # Not reachable from knn_laplacian (some neighbour always spans the leading
    # tangent axis), but the cell builder refuses rather than returning NaN.
    from skrpca._planar_cells import _local_voronoi

    x = np.array([[1.0, 0, -1, 0, 2], [0, 0, 0, 0, 0]])
    y = np.array([[0.0, 1, 0, -1, 0], [0, 0, 0, 0, 0]])
    neighbors = np.arange(10).reshape(2, 5)
    with pytest.raises(ValueError, match="point 11: all its 5 neighbours project onto it"):
        _local_voronoi(x, y, neighbors, first=10)
    area, *_ = _local_voronoi(x[:1], y[:1], neighbors[:1])
    np.testing.assert_allclose(area, 1.0, rtol=1e-12)



def test_a_cut_through_the_point_of_the_duals_does_not_grow_the_cell():
    # A point on the straight side of its neighbourhood (the x axis) has its duals
    # taken around a point moved towards the neighbourhood's centroid; a half-plane
    # y <= 0.01 just above it (the cut of a hole) must keep it inside: moved across
    # it, the cell lost its hull and was left to the square of the neighbourhood.
    from skrpca._planar_cells import _hull_clipped_cells

    rng = np.random.default_rng(3)
    angle, radius = rng.uniform(0.2, np.pi - 0.2, 28), rng.uniform(0.3, 2.0, 28)
    x = np.concatenate([[0.4, -0.4], radius * np.cos(angle)])[None]
    y = np.concatenate([[0.0, 0.0], radius * np.sin(angle)])[None]
    squared = x * x + y * y
    args = (x, y, np.arange(1, 31)[None], np.ones_like(x, dtype=bool), squared,
            squared.max(axis=1, keepdims=True), np.zeros(1, dtype=int), None)
    plain = _hull_clipped_cells(*args)[0]
    extra = (np.array([[0.0]]), np.array([[1.0]]), np.array([[0.01]]),
             np.array([[True]]))
    cut = _hull_clipped_cells(*args, extra=extra)[0]
    # Against the intersection of the half-planes: the neighbours' bisectors, the
    # hull's edge along the axis (y >= 0) and the cut.
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    q = np.column_stack([x[0], y[0]])
    planes = np.vstack([np.column_stack([q, -0.5 * np.sum(q * q, axis=1)]),
                        [[0.0, -1.0, 0.0], [0.0, 1.0, -0.01]]])
    corners = HalfspaceIntersection(planes, np.array([0.0, 0.005])).intersections
    np.testing.assert_allclose(cut[0], ConvexHull(corners).volume, rtol=1e-10)
    assert cut[0] < 0.1 * plain[0]
