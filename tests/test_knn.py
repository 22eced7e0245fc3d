"""Tests of the point-cloud Laplacian against Delaunay/Voronoi (qhull) and l(l+1)."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial import Delaunay, Voronoi
from test_cotangent import sphere_spectrum_error

from skrpca import Laplacian, cotangent_laplacian, knn_laplacian


def sphere_points(n_points, seed):
    """Uniform random points on the unit sphere."""
    P = np.random.default_rng(seed).standard_normal((n_points, 3))
    return P / np.linalg.norm(P, axis=1, keepdims=True)


def polygon_area(vertices):
    x, y = vertices.T
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_sphere_spectrum_meets_the_target_and_does_not_grow_with_n():
    errors = {}
    for n_points in (8000, 32000):
        lap = knn_laplacian(sphere_points(n_points, seed=n_points))
        np.testing.assert_allclose(lap.mass.sum(), 4 * np.pi, rtol=5e-3)
        errors[n_points] = sphere_spectrum_error(lap)
    assert errors[8000] < 0.02
    assert errors[32000] < 0.02
    assert errors[32000] <= errors[8000]


def test_identities_on_the_sphere():
    lap = knn_laplacian(sphere_points(2000, seed=1))
    W = lap.stiffness
    assert abs(W - W.T).max() == 0
    np.testing.assert_allclose(W @ np.ones(lap.n_vertices), 0, atol=1e-12 * abs(W).max())
    off_diagonal = W - sp.diags(W.diagonal())
    assert off_diagonal.data.max() <= 0
    assert lap.n_connected_components == 1
    # About six Voronoi neighbours per point, as for any planar tiling.
    assert 5.5 < (W.nnz - lap.n_vertices) / lap.n_vertices < 7.5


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


def test_triangular_lattice_by_hand():
    # Unit triangular lattice: the cell is a regular hexagon of side 1 / sqrt(3)
    # and area sqrt(3) / 2, and w = (1 / sqrt(3)) / 1 = cot(60 degrees) per neighbour.
    i, j = np.meshgrid(np.arange(12), np.arange(12), indexing="ij")
    x = (i + 0.5 * j).ravel()
    y = (np.sqrt(3) / 2 * j).ravel()
    P = np.column_stack([x, y, np.zeros_like(x)])
    lap = knn_laplacian(P, n_neighbors=18)
    center = 6 * 12 + 6
    row = lap.stiffness[center].toarray().ravel()
    assert np.count_nonzero(row) == 7
    np.testing.assert_allclose(row[center], 6 / np.sqrt(3), rtol=1e-12)
    np.testing.assert_allclose(np.sort(row[row < 0]), -1 / np.sqrt(3), rtol=1e-12)
    np.testing.assert_allclose(lap.mass[center], np.sqrt(3) / 2, rtol=1e-12)


def test_open3d_point_clouds_give_the_same_matrices():
    o3d = pytest.importorskip("open3d")
    P = sphere_points(500, seed=4)
    legacy = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    tensor = o3d.t.geometry.PointCloud(o3d.core.Tensor(P))
    reference = knn_laplacian(P)
    for cloud in (legacy, tensor):
        lap = knn_laplacian(cloud)
        assert isinstance(lap, Laplacian)
        assert abs(lap.stiffness - reference.stiffness).max() == 0
        np.testing.assert_array_equal(lap.mass, reference.mass)


def test_n_jobs_does_not_change_the_result():
    P = sphere_points(500, seed=5)
    a, b = knn_laplacian(P), knn_laplacian(P, n_jobs=-1)
    assert abs(a.stiffness - b.stiffness).max() == 0


# --- degenerate clouds: a documented finite result ------------------------------


def test_collinear_cloud_gives_a_finite_chain():
    P = np.column_stack([np.arange(40.0), np.zeros(40), np.zeros(40)])
    lap = knn_laplacian(P, n_neighbors=6)
    # Only the two nearest points bound a cell along the line.
    W = lap.stiffness.toarray()
    assert np.all(np.isfinite(W)) and np.all(lap.mass > 0)
    interior = W[10]
    assert np.count_nonzero(interior) == 3 and interior[9] == interior[11] < 0
    assert lap.n_connected_components == 1


def test_thin_double_sheet_ignores_the_point_across():
    # Two grids 1e-13 apart: each point's twin projects onto the point itself.
    g = np.arange(8.0)
    grid = np.array([[x, y, 0.0] for x in g for y in g])
    P = np.vstack([grid, grid + [0, 0, 1e-13]])
    lap = knn_laplacian(P, n_neighbors=16)
    assert np.all(np.isfinite(lap.stiffness.data)) and np.all(lap.mass > 0)
    center = 3 * 8 + 3
    np.testing.assert_allclose(lap.mass[center], 1.0, rtol=1e-9)


# --- invalid input ------------------------------------------------------------


def test_duplicate_points_raise():
    P = sphere_points(100, seed=6)
    P[70] = P[20]
    with pytest.raises(ValueError, match="points 20 and 70 are at the same position"):
        knn_laplacian(P)


def test_too_few_points_raise():
    with pytest.raises(ValueError, match=r"more than n_neighbors=30 points, got 30"):
        knn_laplacian(sphere_points(30, seed=7))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"n_neighbors": 2}, ValueError, "n_neighbors must be >= 3, got 2"),
        ({"n_neighbors": 10.0}, TypeError, "n_neighbors must be an integer"),
        ({"n_jobs": 0}, ValueError, "n_jobs must be a nonzero integer or None, got 0"),
        ({"n_jobs": "all"}, TypeError, "n_jobs must be an integer"),
    ],
)
def test_invalid_parameters_raise(kwargs, error, match):
    with pytest.raises(error, match=match):
        knn_laplacian(sphere_points(100, seed=8), **kwargs)


def test_invalid_points_raise():
    P = sphere_points(100, seed=9)
    P[5, 1] = np.nan
    with pytest.raises(ValueError, match=r"NaN or infinite coordinates \(first at point 5\)"):
        knn_laplacian(P)
    with pytest.raises(ValueError, match=r"points must be a 2-D \(n_points, 3\) array"):
        knn_laplacian(P[:, :2])
