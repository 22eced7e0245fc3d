"""Tests of the point-cloud Laplacian: spectra, boundaries, poses and bad input."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from scipy.spatial import ConvexHull
from conftest import assert_valid_laplacian, fuzz, random_positions
from test_cotangent import sphere_spectrum_error

from skrpca import Laplacian, RegularizedPCA, cotangent_laplacian, knn_laplacian


def sphere_points(n_points, seed):
    """Uniform random points on the unit sphere."""
    P = np.random.default_rng(seed).standard_normal((n_points, 3))
    return P / np.linalg.norm(P, axis=1, keepdims=True)


def square_grid(n):
    """The unit square grid of n x n points in the plane z = 0; point k is (k % n, k // n)."""
    xy = np.stack(np.meshgrid(np.arange(float(n)), np.arange(float(n))), -1).reshape(-1, 2)
    return np.column_stack([xy, np.zeros(len(xy))])


def triangular_lattice(n):
    """n x n points of the unit triangular lattice in the plane z = 0."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x = (i + 0.5 * j).ravel()
    y = (np.sqrt(3) / 2 * j).ravel()
    return np.column_stack([x, y, np.zeros_like(x)])


def cylinder_grid(n_around, n_along):
    """A grid of square cells on the unit cylinder: rings of n_around points."""
    step = 2 * np.pi / n_around
    angle, z = np.meshgrid(step * np.arange(n_around), step * np.arange(n_along))
    return np.column_stack([np.cos(angle).ravel(), np.sin(angle).ravel(), z.ravel()])


def assert_valid_operator(lap):
    assert_valid_laplacian(lap, nonpositive_weights=True)


def random_rotation(seed):
    return np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))[0]


def test_sphere_spectrum_meets_the_target_and_does_not_grow_with_n():
    errors = {}
    for n_points in (8000, 32000):
        lap = knn_laplacian(sphere_points(n_points, seed=n_points))
        np.testing.assert_allclose(lap.mass.sum(), 4 * np.pi, rtol=5e-3)
        errors[n_points] = sphere_spectrum_error(lap)
    assert errors[8000] < 0.02
    assert errors[32000] < 0.02
    assert errors[32000] <= errors[8000]


def square_neumann_error(lap, n_eigenvalues=15):
    """Mean relative error of the first nonzero eigenvalues against pi^2 (i^2 + j^2)."""
    i, j = np.meshgrid(np.arange(8), np.arange(8))
    expected = np.sort(np.pi**2 * (i**2 + j**2).ravel())[1 : n_eigenvalues + 1]
    values = eigsh(lap.stiffness, n_eigenvalues + 1, M=sp.diags(lap.mass), sigma=-1e-6)[0]
    values = np.sort(values)[1:]
    return np.mean(np.abs(values - expected) / expected)


def square_points(n_points, seed):
    """Uniform random points of the unit square in the plane z = 0."""
    xy = np.random.default_rng(seed).uniform(0, 1, (n_points, 2))
    return np.column_stack([xy, np.zeros(n_points)])


@pytest.mark.parametrize("n_points", [2000, 8000])
def test_open_square_mass_and_neumann_spectrum(n_points):
    # Free boundary: the Neumann eigenvalues of the unit square, pi^2 (i^2 + j^2).
    P = square_points(n_points, seed=n_points)
    lap = knn_laplacian(P)
    hull = ConvexHull(P[:, :2]).volume
    assert 0.98 * hull < lap.mass.sum() <= hull * (1 + 1e-12)
    np.testing.assert_allclose(lap.mass.sum(), 1.0, rtol=0.02)
    error = square_neumann_error(lap)
    assert error < 0.03
    robust_laplacian = pytest.importorskip("robust_laplacian")
    L, M = robust_laplacian.point_cloud_laplacian(P)
    assert error < square_neumann_error(Laplacian(L, M))


@pytest.mark.parametrize("rotated", [False, True])
def test_pixel_grid_mass_is_the_area_it_spans(rotated):
    # An 8 x 8 grid of unit spacing spans [0, 7]^2: cells are clipped to it, so
    # the corner cells are 0.5 x 0.5, the other boundary cells 1 x 0.5, and a
    # boundary edge gets half the weight of an interior one (a side of 0.5 at
    # distance 1), as the cotangent Laplacian of the grid's triangulation does.
    n = 8
    P = square_grid(n)
    if rotated:
        P = P @ random_rotation(20).T + [1.0, 2.0, 3.0]
    lap = knn_laplacian(P)
    expected = np.ones((n, n))
    expected[[0, -1], :] *= 0.5
    expected[:, [0, -1]] *= 0.5
    np.testing.assert_allclose(lap.mass, expected.ravel(), rtol=1e-12)
    np.testing.assert_allclose(lap.mass.sum(), 49.0, rtol=1e-12)
    W = lap.stiffness.toarray()
    np.testing.assert_allclose([W[0, 1], W[0, n], W[1, 2], W[1, n + 1]], [-0.5, -0.5, -0.5, -1],
                               rtol=1e-12)
    np.testing.assert_allclose(W[0, n + 1], 0, atol=1e-12)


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


def structured_clouds():
    rng = np.random.default_rng(11)
    grid = square_grid(12)
    return {
        "square grid": grid,
        "rotated square grid": grid @ random_rotation(12).T,
        # Collinear and cocircular up to rounding only.
        "jittered square grid": grid + 1e-13 * rng.standard_normal(grid.shape),
        "triangular lattice": triangular_lattice(12),
        "cylinder grid": cylinder_grid(24, 12),
        "grid of a coarse cylinder": cylinder_grid(8, 30),
    }


@pytest.mark.parametrize("n_neighbors", [8, 30, 60])
@pytest.mark.parametrize("name", list(structured_clouds()))
def test_structured_clouds_give_valid_operators(name, n_neighbors):
    P = structured_clouds()[name]
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        lap = knn_laplacian(P, n_neighbors=n_neighbors)
    assert_valid_operator(lap)
    assert lap.n_connected_components == 1


@pytest.mark.parametrize("scale", [2.0**-500, 1e-150, 1e-100, 1e100, 1e150])
def test_the_scale_of_the_points_only_scales_the_mass(scale):
    rng = np.random.default_rng(13)
    P = np.column_stack([rng.uniform(0, 1, (400, 2)), 0.1 * rng.uniform(0, 1, 400) ** 2])
    reference = knn_laplacian(P, n_neighbors=20)
    lap = knn_laplacian(P * scale, n_neighbors=20)
    W, W0 = lap.stiffness.toarray(), reference.stiffness.toarray()
    np.testing.assert_allclose(W, W0, rtol=1e-9, atol=1e-9 * np.abs(W0).max())
    np.testing.assert_allclose(lap.mass / scale**2, reference.mass, rtol=1e-9)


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
    for empty in (o3d.geometry.PointCloud(), o3d.t.geometry.PointCloud()):
        with pytest.raises(ValueError, match="points must hold at least one point"):
            knn_laplacian(empty)


def test_files_meshes_and_planar_points_give_the_matrices_of_their_vertices(tmp_path):
    from skrpca import write_mesh

    P = sphere_points(400, seed=8)
    reference = knn_laplacian(P)
    path = tmp_path / "scan.ply"
    write_mesh(path, P)
    sources = [path, str(path)]
    try:
        import open3d as o3d
    except ImportError:  # the files and the planar points below are checked without it
        pass
    else:
        sources.append(o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(P),
                                                 o3d.utility.Vector3iVector(np.zeros((0, 3)))))
        tensor_mesh = o3d.t.geometry.TriangleMesh()
        tensor_mesh.vertex.positions = o3d.core.Tensor(P)
        sources.append(tensor_mesh)
    try:
        import trimesh
    except ImportError:
        pass
    else:
        sources += [trimesh.PointCloud(P), trimesh.Trimesh(P, np.zeros((0, 3), int))]
    for source in sources:
        lap = knn_laplacian(source)
        assert abs(lap.stiffness - reference.stiffness).max() == 0, source
        np.testing.assert_array_equal(lap.mass, reference.mass)
    with pytest.raises(FileNotFoundError, match="no such mesh file"):
        knn_laplacian(tmp_path / "missing.ply")
    # Planar points are taken at z = 0, one pose or several.
    xy = np.random.default_rng(9).random((300, 2))
    flat = knn_laplacian(np.c_[xy, np.zeros(300)])
    for planar in (xy, xy[np.newaxis], [xy, xy]):
        lap = knn_laplacian(planar)
        assert abs(lap.stiffness - flat.stiffness).max() == 0
        np.testing.assert_array_equal(lap.mass, flat.mass)


@pytest.mark.parametrize("n_jobs", [-1, -2, -100, 2, 10**6])
def test_n_jobs_does_not_change_the_result(n_jobs):
    P = sphere_points(500, seed=5)
    a, b = knn_laplacian(P), knn_laplacian(P, n_jobs=n_jobs)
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


def test_square_sampled_at_two_densities_keeps_its_area():
    # The unit square, jittered grids of spacing 1/60 on its left half and
    # 1/20 on its right half, the border points on the square's sides: the
    # change of density down the middle is no border, and the masses sum to
    # the square's area.
    rng = np.random.default_rng(1)
    parts = []
    for lo, hi, n in ((0.0, 0.5, 31), (0.5, 1.0, 11)):
        gx, gy = np.meshgrid(np.linspace(lo, hi, n), np.linspace(0, 1, 2 * n - 1), indexing="ij")
        xy = np.c_[gx.ravel(), gy.ravel()]
        step = (hi - lo) / (n - 1)
        inside = (xy > 1e-9).all(axis=1) & (xy < 1 - 1e-9).all(axis=1)
        inside &= np.abs(xy[:, 0] - 0.5) > 1e-9
        xy[inside] += rng.uniform(-0.2, 0.2, (inside.sum(), 2)) * step
        parts.append(xy)
    xy = np.unique(np.concatenate(parts).round(12), axis=0)
    P = np.c_[xy, np.zeros(len(xy))]
    lap = knn_laplacian(P)
    assert abs(lap.mass.sum() - 1.0) < 0.02


def voronoi_areas_in_the_unit_square(xy):
    """The areas of the Voronoi cells of planar points clipped to the unit square
    (the points mirrored across its sides bound the cells there)."""
    from scipy.spatial import Voronoi

    mirrored = np.vstack([xy, xy * [-1, 1], xy * [1, -1], [2, 0] + xy * [-1, 1],
                          [0, 2] + xy * [1, -1]])
    diagram = Voronoi(mirrored)
    areas = np.empty(len(xy))
    for i in range(len(xy)):
        corners = diagram.vertices[diagram.regions[diagram.point_region[i]]]
        centre = corners.mean(axis=0)
        corners = corners[np.argsort(np.arctan2(*(corners - centre).T[::-1]))]
        x, y = corners.T
        areas[i] = 0.5 * abs(np.sum(x * np.roll(y, -1) - y * np.roll(x, -1)))
    return areas


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_a_change_of_density_is_no_border(seed):
    # The unit square, 16 times denser on its left half: the cells along the change
    # of density are its Voronoi cells, not clipped as if the sparse side were a
    # hole (they were 0.945 of their area with seed 2).
    rng = np.random.default_rng(seed)
    xy = np.vstack([rng.uniform((0, 0), (0.5, 1), (3765, 2)),
                    rng.uniform((0.5, 0), (1, 1), (235, 2))])
    lap = knn_laplacian(np.c_[xy, np.zeros(len(xy))])
    band = (np.abs(xy[:, 0] - 0.5) < 0.1) & (np.abs(xy[:, 1] - 0.5) < 0.4)
    true = voronoi_areas_in_the_unit_square(xy)
    assert lap.mass[band].sum() / true[band].sum() > 0.96


def first_nonzero_eigenvalues(lap, count):
    values = eigsh(lap.stiffness.tocsc(), k=count + 1, M=sp.diags(lap.mass), sigma=-1e-3,
                   which="LM")[0]
    return np.sort(values)[1:]


def test_stray_points_off_the_surface_add_no_mode_of_low_frequency():
    # 3000 points of the unit sphere and 10 stray points, 2 to 10 radii away: their
    # cells, reaching to the surface, were up to 1900 times a surface point's and
    # weakly joined to it, which gave eigenvalues of 0.03 to 0.8 below the first of
    # the sphere (2). Each now gets a cell like its neighbours'.
    P = sphere_points(3000, seed=3)
    rng = np.random.default_rng(4)
    directions = sphere_points(10, seed=5)
    strays = directions * rng.uniform(2, 10, (10, 1))
    with pytest.warns(UserWarning, match="10 points .the first: point 3000. stand off"):
        lap = knn_laplacian(np.vstack([P, strays]))
    assert_valid_operator(lap)
    assert sp.csgraph.connected_components(lap.stiffness, directed=False)[0] == 1
    clean = knn_laplacian(P)
    ratio = lap.mass[3000:] / np.median(clean.mass)
    assert ratio.min() > 0.3 and ratio.max() < 3
    np.testing.assert_allclose(lap.mass[:3000].sum(), clean.mass.sum(), rtol=1e-3)
    expected = np.repeat([2.0, 6.0], [3, 5])  # l (l + 1), 2l + 1 times
    np.testing.assert_allclose(first_nonzero_eigenvalues(clean, 8), expected, rtol=0.01)
    np.testing.assert_allclose(first_nonzero_eigenvalues(lap, 8),
                               first_nonzero_eigenvalues(clean, 8), rtol=0.01)


def test_a_stray_point_whose_own_cell_would_overflow():
    # 1e154 radii out, the cell the stray point would get is past the range of
    # doubles: it is replaced before the range is checked.
    P = np.vstack([sphere_points(2000, seed=12), [[1e154, 0, 0]]])
    with pytest.warns(UserWarning, match="stand off the cloud"):
        lap = knn_laplacian(P)
    assert_valid_operator(lap)
    np.testing.assert_allclose(lap.mass[:-1].sum(), 4 * np.pi, rtol=0.01)


def test_a_stray_point_between_two_pieces_joins_one_of_them():
    # Two unit spheres 10 apart and a stray point midway: its 6 nearest lie on both,
    # and joined to all of them it made one piece of two (an eigenvalue of 0.086).
    P = np.vstack([sphere_points(2000, seed=10) - [5, 0, 0],
                   sphere_points(2000, seed=11) + [5, 0, 0], [[0, 0, 0]]])
    with pytest.warns(UserWarning, match="1 points .the first: point 4000. stand off"):
        lap = knn_laplacian(P)
    assert sp.csgraph.connected_components(lap.stiffness, directed=False)[0] == 2
    np.testing.assert_allclose(first_nonzero_eigenvalues(lap, 2)[1:], 2.0, rtol=0.01)


def test_points_of_a_surface_are_not_taken_for_stray_points():
    # A density change of 100 times across the square, and sparse subsets of the
    # horse: the far-apart points lie on the surface, and keep their own cells.
    from skrpca._knn import _isolated, _sites

    rng = np.random.default_rng(6)
    dense = rng.random((20000, 2)) * [0.5, 1]
    sparse = rng.random((200, 2)) * [0.5, 1] + [0.5, 0]
    square = np.c_[np.vstack([dense, sparse]), np.zeros(20200)]
    clouds = [square, sphere_points(20000, seed=7)]
    from skrpca.datasets import load_tosca_horse

    horse = load_tosca_horse().vertices[0]
    clouds += [horse, horse[rng.random(len(horse)) < 0.1]]
    for P in clouds:
        poses = P[np.newaxis] / np.abs(P).max()
        _, sites, _, neighbors = _sites(poses, 30, 1)
        assert not _isolated(poses[:, sites], neighbors)[0].any()


# --- invalid input ------------------------------------------------------------


def clouds_as_they_come():
    """Small clouds with each kind of defect the builder accepts."""
    P = sphere_points(300, seed=21)
    copies = P.copy()
    copies[::10] = P[1::10]
    near = P.copy()
    near[::10] = P[1::10] + 1e-12
    line = np.column_stack([np.linspace(0, 1, 60), np.zeros(60), np.zeros(60)])
    return {
        "duplicates": copies,
        "near duplicates": near,
        "fewer points than n_neighbors": P[:20],
        "collinear": line,
        "planar": square_points(300, seed=22),
        "pixel grid": square_grid(8),
        "two sheets": np.vstack([square_grid(8), square_grid(8) + [0, 0, 1e-4]]),
    }


@pytest.mark.parametrize("name", list(clouds_as_they_come()))
def test_clouds_as_they_come_give_operators_that_fit(name):
    P = clouds_as_they_come()[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        lap = knn_laplacian(P)
    assert_valid_operator(lap)
    rng = np.random.default_rng(4)
    X = np.sin(P @ rng.normal(size=(3, 10))).T + 0.1 * rng.normal(size=(10, len(P)))
    model = RegularizedPCA(n_components=4, mu=0.5, laplacian=lap).fit(X)
    assert np.all(np.isfinite(model.components_))


def test_equal_distances_do_not_make_the_order_of_the_points_matter():
    # A cylinder sampled on a grid: every point has neighbours at exactly equal
    # distances, which are ordered by position, not by index. Permuted points give
    # the permuted operator, and two equal poses the operator of one.
    angle, height = np.meshgrid(np.linspace(0, 2 * np.pi, 40, endpoint=False),
                                np.linspace(0, 2, 15))
    P = np.column_stack([np.cos(angle.ravel()), np.sin(angle.ravel()), height.ravel()])
    perm = np.random.default_rng(7).permutation(len(P))
    one = knn_laplacian(P)
    permuted = knn_laplacian(P[perm])
    W = one.stiffness.tocsr()[perm][:, perm]
    assert abs(W - permuted.stiffness).max() <= 1e-14 * abs(W).max()
    np.testing.assert_allclose(permuted.mass, one.mass[perm], rtol=1e-14)
    twice = knn_laplacian(np.stack([P, P]))
    assert abs(twice.stiffness - one.stiffness).max() == 0
    np.testing.assert_array_equal(twice.mass, one.mass)


def test_close_neighbours_lifted_steeply_stay_on_the_sheet():
    # Copies of 400 points moved by a thousandth of the spacing in random
    # directions (not merged: farther than 1e-6 of it): each rises steeply above
    # its twin's plane, yet is on the sheet. The pairs stay joined and the masses
    # keep the sphere's area.
    P = sphere_points(4000, seed=24)
    rng = np.random.default_rng(2)
    spacing = np.sqrt(4 * np.pi / len(P))
    shift = rng.normal(size=(400, 3))
    copies = P[:400] + 1e-3 * spacing * shift / np.linalg.norm(shift, axis=1, keepdims=True)
    lap = knn_laplacian(np.vstack([P, copies]))
    W = lap.stiffness.tocsr()
    joined = np.asarray(W[np.arange(400), 4000 + np.arange(400)]).ravel() < 0
    assert joined.all()
    assert abs(lap.mass.sum() / (4 * np.pi) - 1) < 5e-3


def test_more_near_duplicates_than_neighbours_merge_into_one_site():
    # Forty copies of one point a billionth apart (a scanner repeating a point): each
    # copy's 30 nearest neighbours are copies, so its own neighbourhood sets no
    # scale; the cloud's median one does, and the copies merge into one site.
    P = sphere_points(600, seed=23)
    cluster = P[0] + 1e-9 * np.random.default_rng(1).normal(size=(40, 3))
    with pytest.warns(UserWarning, match="640 points give 600 sites"):
        lap = knn_laplacian(np.vstack([P, cluster]))
    clean = knn_laplacian(P)
    np.testing.assert_allclose(lap.mass.sum(), clean.mass.sum(), rtol=1e-12)
    np.testing.assert_allclose(lap.mass[600:], clean.mass[0] / 41, rtol=1e-12)
    assert lap._lambda_1() == pytest.approx(clean._lambda_1(), rel=1e-10)


def test_duplicate_points_share_the_cell_of_their_position():
    P = sphere_points(400, seed=6)
    P[70] = P[20]
    with pytest.warns(UserWarning, match=r"1 points coincide .* 400 points give 399 sites"):
        lap = knn_laplacian(P)
    reference = knn_laplacian(np.delete(P, 70, axis=0))  # point 20 keeps its index
    np.testing.assert_allclose(lap.mass[[20, 70]], reference.mass[20] / 2, rtol=1e-12)
    np.testing.assert_allclose(lap.mass.sum(), reference.mass.sum(), rtol=1e-12)
    W, W0 = lap.stiffness.toarray(), reference.stiffness.toarray()
    others = np.delete(np.arange(400), 70)
    # Each copy is joined to the cell's neighbours with half the weight, not to its twin.
    np.testing.assert_allclose(W[20, others], np.where(others == 20, W0[20, 20], W0[20]) / 2,
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(W[70], W[20][np.r_[0:20, 70, 21:70, 20, 71:400]], rtol=1e-12)
    assert W[20, 70] == 0
    keep = np.ones(400, dtype=bool)
    keep[[20, 70]] = False
    np.testing.assert_allclose(W[np.ix_(keep, keep)], W0[np.ix_(keep[others], keep[others])],
                               rtol=1e-12, atol=1e-15)
    assert lap.n_connected_components == 1


def test_many_copies_of_one_point_are_merged():
    P = np.vstack([sphere_points(200, seed=16), np.repeat([[0.0, 0.0, 1.0]], 50, axis=0)])
    with pytest.warns(UserWarning, match=r"49 points coincide .* 250 points give 201 sites"):
        lap = knn_laplacian(P)
    assert_valid_operator(lap)
    np.testing.assert_allclose(lap.mass[200:], lap.mass[200], rtol=1e-12)
    np.testing.assert_allclose(lap.mass.sum(), 4 * np.pi, rtol=0.05)


@pytest.mark.parametrize("gap, merged", [(1e-170, True), (1e-9, True), (1e-4, False)])
def test_nearly_coincident_points(gap, merged):
    # Spacing about 0.15: a gap below 1e-6 of the neighbourhood radius is merged.
    P = sphere_points(600, seed=14)
    P[70] = P[20] + [gap, 0.0, 0.0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lap = knn_laplacian(P)
    assert any("coincide" in str(w.message) for w in caught) == merged
    assert_valid_operator(lap)
    if merged:
        assert lap.mass[20] == lap.mass[70]
    else:
        assert lap.stiffness[20, 70] < 0


def test_clouds_smaller_than_n_neighbors_use_all_points():
    P = sphere_points(12, seed=7)
    with pytest.warns(UserWarning, match=r"n_neighbors=30 but the cloud has only 12 distinct "
                                         r"points; using n_neighbors=11"):
        lap = knn_laplacian(P)
    assert_valid_operator(lap)
    # Three points: the triangle's own Voronoi cells, clipped to the triangle.
    triangle = np.array([[0.0, 0, 0], [4, 0, 0], [0, 3, 0]])
    with pytest.warns(UserWarning, match="using n_neighbors=2"):
        lap = knn_laplacian(triangle, n_neighbors=3)
    assert_valid_operator(lap)
    np.testing.assert_allclose(lap.mass.sum(), 6.0, rtol=1e-12)


@pytest.mark.parametrize("P", [np.zeros((5, 3)), np.repeat([[0.0, 0, 0], [1, 0, 0]], 3, axis=0)])
def test_fewer_than_three_distinct_points_raise(P):
    with pytest.raises(ValueError, match=r"at least 3 distinct points for a surface, got"):
        knn_laplacian(P)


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
        knn_laplacian(P[:, :1])


@pytest.mark.parametrize("scale", [1e-160, 1e160])
def test_cell_areas_outside_double_precision_raise(scale):
    with pytest.raises(ValueError, match=r"cell area of point 0 .* outside the range of double"):
        knn_laplacian(square_grid(6) * scale, n_neighbors=8)


# --- properties on random small clouds, degenerate ones included -----------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

PROPERTY_SETTINGS = settings(
    max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


@st.composite
def small_clouds(draw, generic=False):
    """Random clouds of 4 to 40 points: in space, on a plane, on a line, on a
    coarse lattice, or with exact copies (only exact copies and points in
    general position with ``generic``); and an n_neighbors from 3 to 12."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n_points = draw(st.integers(4, 40))
    kinds = ["space", "plane", "copies"] + ([] if generic else ["line", "lattice", "near"])
    kind = draw(st.sampled_from(kinds))
    P = rng.normal(size=(n_points, 3))
    if kind == "plane":
        P[:, 2] = 0.0
    elif kind == "line":
        P = np.outer(rng.normal(size=n_points), rng.normal(size=3))
    elif kind == "lattice":
        P = rng.integers(-2, 3, size=(n_points, 3)).astype(float)
    elif kind in ("copies", "near"):
        copies = rng.integers(0, n_points, size=n_points // 3)
        P[rng.integers(0, n_points, size=copies.size)] = P[copies] + (
            1e-12 * rng.normal(size=(copies.size, 3)) if kind == "near" else 0.0
        )
    return P, draw(st.integers(3, 12))


def build_cloud_quietly(P, n_neighbors):
    """The operator, or None where the cloud has fewer than 3 distinct points."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            return knn_laplacian(P, n_neighbors=n_neighbors)
        except ValueError as exc:
            assert "at least 3 distinct points" in str(exc)
            assert len(np.unique(P, axis=0)) < 3
            return None


@PROPERTY_SETTINGS
@given(small_clouds())
def test_random_clouds_give_graph_laplacians_with_positive_mass(cloud):
    lap = build_cloud_quietly(*cloud)
    if lap is not None:
        assert_valid_operator(lap)


@PROPERTY_SETTINGS
@given(small_clouds(generic=True), st.randoms(use_true_random=False))
def test_relabelling_points_permutes_the_operator(cloud, random):
    P, n_neighbors = cloud
    lap = build_cloud_quietly(P, n_neighbors)
    perm = np.array(random.sample(range(len(P)), len(P)))
    relabelled = build_cloud_quietly(P[perm], n_neighbors)
    W, W2 = lap.stiffness.toarray(), relabelled.stiffness.toarray()
    np.testing.assert_allclose(W2, W[np.ix_(perm, perm)], rtol=0, atol=1e-9 * np.abs(W).max())
    np.testing.assert_allclose(relabelled.mass, lap.mass[perm], rtol=1e-9)


@PROPERTY_SETTINGS
@given(small_clouds(generic=True), st.integers(0, 2**32 - 1), st.floats(1e-3, 1e3))
def test_cloud_rigid_motions_change_nothing_and_scaling_scales_the_mass(cloud, seed, scale):
    P, n_neighbors = cloud
    lap = build_cloud_quietly(P, n_neighbors)
    rng = np.random.default_rng(seed)
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    moved = build_cloud_quietly(P @ rotation.T + rng.uniform(-10, 10, 3), n_neighbors)
    scaled = build_cloud_quietly(scale * P, n_neighbors)
    W = lap.stiffness.toarray()
    np.testing.assert_allclose(moved.stiffness.toarray(), W, rtol=0, atol=1e-7 * np.abs(W).max())
    np.testing.assert_allclose(moved.mass, lap.mass, rtol=1e-7)
    np.testing.assert_allclose(scaled.stiffness.toarray(), W, rtol=0, atol=1e-9 * np.abs(W).max())
    np.testing.assert_allclose(scaled.mass, scale**2 * lap.mass, rtol=1e-9)


def random_cloud_input(rng):
    """A cloud and n_neighbors, valid or broken in one of the ways a caller might break them."""
    P = random_positions(rng, int(rng.integers(1, 40)))
    n_neighbors = int(rng.integers(3, 15))
    if rng.random() < 0.15:
        n_neighbors = rng.choice([2, 0, -1, 3.5, None])
    return P, n_neighbors


def test_fuzz_cloud_builder_raises_cleanly_or_returns_a_valid_operator():
    outcomes = fuzz(
        lambda P, n_neighbors: knn_laplacian(P, n_neighbors=n_neighbors),
        random_cloud_input, assert_valid_operator, count=300, seed=2025,
    )
    assert min(outcomes.values()) > 40


# --- several poses ------------------------------------------------------------


def torus_points(n_points, seed, radius=2.0, tube=0.6):
    """Uniform random points on a torus (by rejection), with its area."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 2 * np.pi, (2, 4 * n_points))
    keep = rng.uniform(0, 1, u.size) < (radius + tube * np.cos(v)) / (radius + tube)
    u, v = u[keep][:n_points], v[keep][:n_points]
    ring = radius + tube * np.cos(v)
    P = np.column_stack([ring * np.cos(u), ring * np.sin(u), tube * np.sin(v)])
    return P, 4 * np.pi**2 * radius * tube


def square_with_holes(n_points, seed):
    """Uniform random points of the unit square outside three discs, with the area."""
    xy = np.random.default_rng(seed).uniform(0, 1, (n_points, 2))
    centres = np.array([[0.3, 0.3], [0.7, 0.6], [0.3, 0.75]])
    radii = np.array([0.12, 0.15, 0.08])
    keep = np.all(np.linalg.norm(xy[:, None] - centres, axis=2) > radii, axis=1)
    return np.column_stack([xy[keep], np.zeros(keep.sum())]), 1 - np.pi * np.sum(radii**2)


@pytest.mark.parametrize(
    "surface", ["sphere", "torus", "square with holes"]
)
def test_masses_sum_to_the_area_of_closed_and_open_surfaces(surface):
    if surface == "sphere":
        P, area = sphere_points(4000, seed=41), 4 * np.pi
    elif surface == "torus":
        P, area = torus_points(6000, seed=42)
    else:
        P, area = square_with_holes(6000, seed=43)
    np.testing.assert_allclose(knn_laplacian(P).mass.sum(), area, rtol=0.02)


def hinged_squares(pose):
    """Two 10 x 10 grids of spacing 0.1: side by side one spacing apart in pose 0, the
    second turned 90 degrees about the line x = 1 and lifted in pose 1. Returns the
    points and the mask of the second grid."""
    g = 0.1 * np.arange(10.0)
    grid = np.array([[x, y, 0.0] for x in g for y in g])
    second = grid + [1.0, 0.0, 0.0]
    if pose == 1:
        second = np.column_stack([np.full(100, 1.0), second[:, 1], second[:, 0] - 0.9 + 0.5])
    return np.vstack([grid, second]), np.repeat([False, True], 100)


def test_parts_that_touch_in_one_pose_only_are_not_joined():
    touching, part = hinged_squares(0)
    apart, _ = hinged_squares(1)
    one = knn_laplacian(touching, n_neighbors=12).stiffness
    assert abs(one[part][:, ~part]).sum() > 0  # the cloud of pose 0 joins them
    lap = knn_laplacian(np.stack([touching, apart]), n_neighbors=12)
    assert_valid_operator(lap)
    assert lap.stiffness[part][:, ~part].nnz == 0
    assert lap.stiffness[~part][:, part].nnz == 0
    # Each grid spans 0.9 x 0.9, in both poses.
    np.testing.assert_allclose(lap.mass[part].sum(), 0.81, rtol=1e-9)
    np.testing.assert_allclose(lap.mass[~part].sum(), 0.81, rtol=1e-9)


def test_one_pose_as_a_3d_array_is_the_2d_operator():
    P = sphere_points(500, seed=44)
    flat, stacked = knn_laplacian(P), knn_laplacian(P[np.newaxis])
    np.testing.assert_array_equal(flat.mass, stacked.mass)
    assert (flat.stiffness != stacked.stiffness).nnz == 0


def test_poses_that_differ_by_a_rigid_motion_give_the_one_pose_operator():
    P = sphere_points(800, seed=45)
    moved = P @ random_rotation(46).T + [3.0, -1.0, 2.0]
    one, two = knn_laplacian(P), knn_laplacian(np.stack([P, moved]))
    np.testing.assert_allclose(two.mass, one.mass, rtol=1e-9)
    np.testing.assert_allclose(two.stiffness.toarray(), one.stiffness.toarray(), atol=1e-9)


def test_neighbours_are_the_nearest_in_the_largest_distance_over_the_poses():
    from skrpca._knn import _nearest
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(47)
    Q = rng.uniform(0, 1, (3, 300, 3))
    Q[1] = Q[0] + 0.2 * rng.uniform(0, 1, (300, 3))  # neighbours reorder between poses
    distances, neighbors = _nearest(Q, cKDTree(Q[0]), np.arange(300), 11, workers=1)
    largest = np.max(np.linalg.norm(Q[:, :, None] - Q[:, None], axis=3), axis=0)
    expected = np.sort(largest, axis=1)[:, :11]
    np.testing.assert_allclose(distances, expected, rtol=1e-12)
    np.testing.assert_allclose(np.take_along_axis(largest, neighbors, axis=1), expected,
                               rtol=1e-12)


def test_invalid_poses_raise():
    P = sphere_points(100, seed=48)
    with pytest.raises(ValueError, match="same points in the same order, got poses of 90, 100"):
        knn_laplacian([P, P[:90]])
    poses = np.stack([P, P])
    poses[1, 7, 2] = np.inf
    with pytest.raises(ValueError, match=r"first at point 7 of pose 1"):
        knn_laplacian(poses)
    with pytest.raises(ValueError, match="at least one pose"):
        knn_laplacian(np.zeros((0, 100, 3)))
    with pytest.raises(ValueError, match=r"\(n_poses, n_points, 3\) array"):
        knn_laplacian(np.zeros((2, 100, 4)))
    with pytest.raises(ValueError, match=r"\(n_poses, n_points, 3\) array"):
        knn_laplacian(np.zeros((1, 2, 100, 3)))


def annulus_grid(n_rings, n_around, inner=0.5, outer=1.0):
    """Points of the annulus on rings, and the faces of its mesh."""
    r, t = np.meshgrid(np.linspace(inner, outer, n_rings),
                       np.linspace(0, 2 * np.pi, n_around, endpoint=False), indexing="ij")
    P = np.column_stack([(r * np.cos(t)).ravel(), (r * np.sin(t)).ravel(), np.zeros(r.size)])
    index = np.arange(r.size).reshape(n_rings, n_around)
    a, b = index[:-1], np.roll(index, -1, axis=1)[:-1]
    c, d = np.roll(index, -1, axis=1)[1:], index[1:]
    faces = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3),
                            np.stack([a, c, b], -1).reshape(-1, 3)])
    return P, faces


@pytest.mark.parametrize("n_rings, n_around", [(6, 30), (15, 80), (30, 160)])
def test_a_hole_with_a_curved_rim_is_not_filled(n_rings, n_around):
    # The hull of a point's neighbours on the rim of a round hole spans part of the
    # hole, and the Voronoi cell reached into it: the inner rim's cells came out 3.6,
    # 2.3 and 3.7 times the mesh's, the first 10 eigenvalues 15%, 2.5% and 2.7% off
    # the mesh's. Where the triangle of the point with two of its neighbours spans an
    # empty disc that the cloud surrounds, the cell is cut as a mesh without that
    # triangle is.
    P, faces = annulus_grid(n_rings, n_around)
    mesh = cotangent_laplacian((P, faces))
    lap = knn_laplacian(P)
    rim = np.isclose(np.hypot(P[:, 0], P[:, 1]), 0.5)
    np.testing.assert_allclose(lap.mass[rim] / mesh.mass[rim], 1.0, atol=0.1)
    np.testing.assert_allclose(lap.mass.sum(), mesh.mass.sum(), rtol=0.005)
    expected = mesh.eigenbasis(11)[0][1:]
    np.testing.assert_allclose(lap.eigenbasis(11)[0][1:], expected, rtol=0.01)


def every_disc_a_hole(answer, monkeypatch):
    """Make the builder's test for holes answer ``answer`` for every disc."""
    import skrpca._knn as knn_module

    monkeypatch.setattr(knn_module, "_surrounded_discs",
                        lambda *args: lambda rows, vx, vy, band: np.full(rows.size, answer))


def test_a_straight_side_sampled_at_random_is_not_cut_as_a_hole(monkeypatch):
    # On the side of a random square the triangles of a point with two neighbours
    # along the side are slivers with large empty discs too, but those reach out of
    # the cloud: the cells keep their area up to the hull. Cut as holes, the square
    # loses 0.7% of its area.
    P = square_points(2000, seed=2000)
    hull = ConvexHull(P[:, :2]).volume
    kept = knn_laplacian(P).mass.sum()
    every_disc_a_hole(True, monkeypatch)
    cut = knn_laplacian(P).mass.sum()
    assert kept > 0.995 * hull
    assert cut < kept - 0.004 * hull


@pytest.mark.parametrize("n_neighbors", [4, 6, 12, 30])
def test_a_cloud_without_holes_has_no_cell_cut_as_one(monkeypatch, n_neighbors):
    # With few neighbours the cell of a point clipped to the hull of its nearest is
    # bounded by neighbours with hull edges between them, whose triangle with it is
    # no Delaunay triangle: its circle may hold points (42 of them at 12 neighbours),
    # and such cells were cut as if at a hole. A hole's disc is empty.
    P = square_points(1000, seed=1)
    cut = knn_laplacian(P, n_neighbors=n_neighbors).mass
    every_disc_a_hole(False, monkeypatch)
    np.testing.assert_array_equal(cut, knn_laplacian(P, n_neighbors=n_neighbors).mass)


def test_another_sheet_below_an_open_boundary_is_not_its_rim(monkeypatch):
    # A square flap 12 spacings above a larger plane: the slivers of the flap's
    # boundary have discs reaching out of the flap, and the plane below, seen in
    # the flap's plane, surrounded them (4 cells were cut, to 0.13 of their size).
    rng = np.random.default_rng(1)
    flap = np.column_stack([rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)])
    below = np.column_stack([rng.uniform(-2, 2, (8000, 2)), np.full(8000, -12 * np.sqrt(4 / 2000))])
    both = knn_laplacian(np.vstack([flap, below])).mass[:2000]
    every_disc_a_hole(False, monkeypatch)
    np.testing.assert_array_equal(both, knn_laplacian(np.vstack([flap, below])).mass[:2000])


@pytest.mark.parametrize("n_patch", [10, 30])
def test_a_piece_of_fewer_points_than_neighbours_is_a_piece_of_its_own(n_patch):
    # A unit square and, 2.5 away in its plane, a patch of fewer points than
    # n_neighbors: the patch's nearest 30 reach into the square, and its cells were
    # joined to it (6 or 7 edges across, 4 to 5 times the patch's area). Past the
    # jump in distance they are another piece, as a mesh of the points would be.
    square = np.c_[np.random.default_rng(1).random((2000, 2)), np.zeros(2000)]
    patch = np.c_[np.random.default_rng(2).random((n_patch, 2)) * 0.5 + [3.0, 0.0],
                  np.zeros(n_patch)]
    lap = knn_laplacian(np.vstack([square, patch]))
    assert lap.n_connected_components == 2
    np.testing.assert_allclose(lap.mass[2000:].sum(), ConvexHull(patch[:, :2]).volume,
                               rtol=1e-6)
