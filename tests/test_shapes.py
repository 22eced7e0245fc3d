"""Poses as samples: stacking, pose groups, Procrustes, errors and mesh files."""

import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sklearn.model_selection import GroupKFold

from skrpca import (
    pose_groups,
    poses_to_samples,
    procrustes_align,
    read_mesh,
    read_meshes,
    relative_rms_error,
    samples_to_poses,
)


@pytest.fixture
def poses():
    return np.random.default_rng(0).normal(size=(4, 25, 3))


# --- stacking -------------------------------------------------------------------------


def test_poses_to_samples_layout_is_coordinate_rows_per_pose(poses):
    X = poses_to_samples(poses)
    assert X.shape == (12, 25)
    for p in range(4):
        for c in range(3):
            np.testing.assert_array_equal(X[3 * p + c], poses[p, :, c])


def test_round_trips(poses):
    np.testing.assert_array_equal(samples_to_poses(poses_to_samples(poses)), poses)
    X = np.random.default_rng(1).normal(size=(9, 7))
    np.testing.assert_array_equal(poses_to_samples(samples_to_poses(X)), X)


def test_integer_poses_become_float():
    X = poses_to_samples(np.arange(6).reshape(1, 2, 3))
    assert X.dtype == np.float64
    np.testing.assert_array_equal(X, [[0, 3], [1, 4], [2, 5]])


@pytest.mark.parametrize(
    "value, error, match",
    [
        (np.zeros((5, 3)), ValueError, r"vertices\[np.newaxis\]"),
        (np.zeros((2, 5, 2)), ValueError, r"shape \(n_poses, n_vertices, 3\)"),
        (np.zeros((0, 5, 3)), ValueError, "at least one pose"),
        (np.full((1, 2, 3), np.nan), ValueError,
         r"NaN coordinates \(first at vertex 0 of pose 0\); if NaN marks .*allow_missing=True"
         r".*RegularizedPCA.complete"),
        (np.array([[[0, 0, 0], [0, np.inf, 0]]]), ValueError,
         r"infinite coordinates \(first at vertex 1 of pose 0\)"),
        (np.zeros((1, 2, 3), dtype=complex), TypeError, "must be real"),
        (np.array([[["a", "b", "c"]]]), TypeError, "real numbers"),
        ([np.zeros((3, 3)), np.zeros((4, 3))], ValueError,
         r"vertices must be an array of shape \(n_poses, n_vertices, 3\); its parts "
         "differ in length"),
    ],
)
def test_poses_to_samples_rejects(value, error, match):
    with pytest.raises(error, match=match):
        poses_to_samples(value)


def test_poses_to_samples_takes_allow_missing_as_a_boolean():
    # A string is no flag: "no" would have let the NaN through.
    with pytest.raises(TypeError, match="allow_missing must be True or False, got 'no'"):
        poses_to_samples(np.full((1, 2, 3), np.nan), allow_missing="no")


@pytest.mark.parametrize(
    "value, error, match",
    [
        (np.zeros((4, 5)), ValueError, "multiple of 3"),
        (np.zeros((0, 5)), ValueError, "multiple of 3"),
        (np.zeros(6), ValueError, "2-D"),
        (np.array([["a"] * 3] * 3), TypeError, "real numbers"),
        (np.ones((3, 4)) + 1j, TypeError, "real numbers"),
        ([[0.0, 1.0], [0.0], [1.0, 2.0]], ValueError,
         r"X must be an array of shape \(3 \* n_poses, n_vertices\); its parts differ"),
    ],
)
def test_samples_to_poses_rejects(value, error, match):
    with pytest.raises(error, match=match):
        samples_to_poses(value)


# --- groups ----------------------------------------------------------------------------


def test_pose_groups_keep_each_pose_in_one_fold(poses):
    X = poses_to_samples(poses)
    groups = pose_groups(len(poses))
    np.testing.assert_array_equal(groups, [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3])
    for _, test in GroupKFold(n_splits=2).split(X, groups=groups):
        held = samples_to_poses(X[test])
        # The held-out rows are whole poses, x, y and z in order.
        matches = [np.flatnonzero([np.array_equal(h, p) for p in poses]) for h in held]
        assert all(len(m) == 1 for m in matches)


@pytest.mark.parametrize(
    "value, error, match",
    [(0, ValueError, ">= 1"), (2.0, TypeError, "integer"), (True, TypeError, "integer")],
)
def test_pose_groups_rejects(value, error, match):
    with pytest.raises(error, match=match):
        pose_groups(value)


# --- Procrustes ------------------------------------------------------------------------


def test_procrustes_recovers_a_known_rigid_motion(poses):
    reference = poses[0]
    rotation = Rotation.from_euler("xyz", [30, -50, 110], degrees=True).as_matrix()
    moved = reference @ rotation.T + np.array([3.0, -2.0, 7.0])
    aligned, rotations, translations = procrustes_align(
        np.stack([reference, moved]), return_transforms=True
    )
    np.testing.assert_allclose(aligned[1], reference, atol=1e-12)
    np.testing.assert_allclose(rotations[1], rotation.T, atol=1e-12)
    np.testing.assert_allclose(rotations[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(aligned[1], moved @ rotations[1].T + translations[1], atol=1e-12)


def test_procrustes_never_reflects(poses):
    mirrored = poses[0] * np.array([-1.0, 1.0, 1.0])
    aligned, rotations, _ = procrustes_align(np.stack([poses[0], mirrored]),
                                             return_transforms=True)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0)
    # And it is the best rotation: scipy's optimum over proper rotations of the
    # centred mirror image.
    reference = poses[0] - poses[0].mean(axis=0)
    moving = mirrored - mirrored.mean(axis=0)
    best, _ = Rotation.align_vectors(reference, moving)
    optimum = np.sum((best.apply(moving) - reference) ** 2)
    error = np.sum((aligned[1] - aligned[1].mean(axis=0) - reference) ** 2)
    assert error == pytest.approx(optimum, rel=1e-10)


def test_procrustes_minimizes_the_weighted_error(poses):
    # Weights that ignore a corrupted half of the vertices give the exact motion.
    reference = poses[0]
    rotation = Rotation.from_rotvec([0.3, 0.2, -0.4]).as_matrix()
    moved = reference @ rotation.T + 1.0
    moved[:10] += np.random.default_rng(2).normal(size=(10, 3))
    weights = np.r_[np.zeros(10), np.ones(15)]
    aligned = procrustes_align(np.stack([moved]), reference, weights=weights)
    np.testing.assert_allclose(aligned[0, 10:], reference[10:], atol=1e-12)
    # Without weights the fit is a compromise, so it is worse on the clean vertices.
    unweighted = procrustes_align(np.stack([moved]), reference)
    assert np.abs(unweighted[0, 10:] - reference[10:]).max() > 1e-3


def test_procrustes_against_a_direct_search(poses):
    # No small perturbation of the returned rotation reduces the error.
    target, source = poses[0], poses[1]
    aligned = procrustes_align(np.stack([source]), target)[0]
    best = np.sum((aligned - target) ** 2)
    centred = aligned - aligned.mean(axis=0)
    for vector in np.random.default_rng(3).normal(scale=1e-3, size=(20, 3)):
        turned = centred @ Rotation.from_rotvec(vector).as_matrix().T + aligned.mean(axis=0)
        assert np.sum((turned - target) ** 2) >= best


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"reference": 4}, "out of range"),
        ({"reference": np.zeros((3, 3))}, r"shape \(25, 3\)"),
        ({"weights": np.ones(3)}, r"shape \(25,\)"),
        ({"weights": -np.ones(25)}, "nonnegative"),
        ({"weights": np.zeros(25)}, "not all zero"),
        ({"weights": np.r_[np.ones(2), np.zeros(23)]}, "pose 0 has 2 vertices.*at least 3"),
        ({"reference": np.r_[np.zeros((23, 3)), np.full((2, 3), np.inf)]}, "infinite"),
    ],
)
def test_procrustes_rejects(poses, kwargs, match):
    with pytest.raises(ValueError, match=match):
        procrustes_align(poses, **kwargs)


def test_procrustes_refuses_a_pose_with_too_few_observed_vertices(poses):
    partial = poses[:2].copy()
    partial[1, 2:] = np.nan
    with pytest.raises(ValueError, match="pose 1 has 2 vertices"):
        procrustes_align(partial)


def test_procrustes_aligns_a_partial_pose_on_its_observed_vertices(poses):
    reference = poses[0]
    rotation = Rotation.from_euler("xyz", [20, 40, -70], degrees=True).as_matrix()
    moved = reference @ rotation.T + np.array([1.0, 2.0, -3.0])
    scan = moved.copy()
    scan[3:11] = np.nan  # a hole
    scan[12, 1] = np.nan  # one coordinate missing: the vertex is not observed
    aligned, rotations, _ = procrustes_align(scan[np.newaxis], reference,
                                             return_transforms=True)
    observed = ~np.isnan(scan).any(axis=1)
    np.testing.assert_allclose(aligned[0, observed], reference[observed], atol=1e-12)
    np.testing.assert_allclose(rotations[0], rotation.T, atol=1e-12)
    assert np.isnan(aligned[0, ~observed]).all()
    # With noise it is the weighted alignment with zero weight on the missing vertices.
    noisy = moved + np.random.default_rng(5).normal(scale=0.05, size=moved.shape)
    scan = noisy.copy()
    scan[~observed] = np.nan
    got = procrustes_align(scan[np.newaxis], reference)[0]
    expected = procrustes_align(noisy[np.newaxis], reference, weights=observed * 1.0)[0]
    np.testing.assert_allclose(got[observed], expected[observed], atol=1e-12)
    # A reference with holes: only the vertices known in both count.
    holed = reference.copy()
    holed[20:] = np.nan
    got = procrustes_align(noisy[np.newaxis], holed)[0]
    expected = procrustes_align(noisy[np.newaxis], reference,
                                weights=np.r_[np.ones(20), np.zeros(5)])[0]
    np.testing.assert_allclose(got, expected, atol=1e-12)


# --- error ----------------------------------------------------------------------------


def test_relative_rms_error_by_hand():
    box = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0], [3.0, 4.0, 12.0]])
    shifted = box + np.array([[1.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])
    # Diagonal 13; unweighted RMS sqrt(1 / 4) = 0.5.
    assert relative_rms_error(box, shifted) == pytest.approx(0.5 / 13)
    # Mass 3 on the moved vertex out of 6: RMS sqrt(3 / 6).
    mass = np.array([3.0, 1.0, 1.0, 1.0])
    assert relative_rms_error(box, shifted, mass) == pytest.approx(np.sqrt(0.5) / 13)
    both = relative_rms_error(np.stack([box, box]), np.stack([box, shifted]), mass)
    np.testing.assert_allclose(both, [0.0, np.sqrt(0.5) / 13])
    # In any unit: the squares of coordinates near 1e160 overflowed to NaN.
    for unit in (1e-160, 1e160):
        assert relative_rms_error(unit * box, unit * shifted, mass) == pytest.approx(
            np.sqrt(0.5) / 13, rel=1e-14)


@pytest.mark.parametrize(
    "truth, approx, match",
    [
        (np.zeros((2, 5, 3)), np.zeros((2, 4, 3)), "expected"),
        (np.zeros((5, 3)), np.zeros((5, 3)), "zero size"),
    ],
)
def test_relative_rms_error_rejects(truth, approx, match):
    with pytest.raises(ValueError, match=match):
        relative_rms_error(truth, approx)


# --- files ----------------------------------------------------------------------------

SQUARE_OBJ = """# a unit square as one quad, with texture and normal indices
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vn 0 0 1
f 1/1/1 2/1/1 3/1/1 4/1/1
"""


def test_read_obj_fans_polygons_and_keeps_vertex_order(tmp_path):
    path = tmp_path / "square.obj"
    path.write_text(SQUARE_OBJ)
    vertices, faces = read_mesh(path)
    np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3]])


def test_read_obj_negative_indices(tmp_path):
    path = tmp_path / "negative.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n")
    np.testing.assert_array_equal(read_mesh(path)[1], [[0, 1, 2]])


def test_a_folder_named_as_a_mesh_is_named(tmp_path):
    (tmp_path / "poses.obj").mkdir()
    with pytest.raises(IsADirectoryError, match="poses.obj is a folder, not a mesh file"):
        read_mesh(tmp_path / "poses.obj")


def test_read_off(tmp_path):
    path = tmp_path / "square.off"
    path.write_text("OFF\n# comment\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    vertices, faces = read_mesh(path)
    assert vertices.shape == (4, 3)
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3]])


def test_read_off_with_several_vertices_to_a_line(tmp_path):
    # A plain OFF file is a stream of numbers: its vertices may share lines.
    path = tmp_path / "stream.off"
    for body in ("0 0 0  1 0 0  1 1 0  0 1 0\n", "0 0 0 1 0 0\n1 1 0 0 1 0\n",
                 "0 0 0 1 0 0 1 1 0\n0 1 0\n"):
        path.write_text("OFF\n4 2 0\n" + body + "3 0 1 2\n3 0 2 3\n")
        vertices, faces = read_mesh(path)
        np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
        np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3]])
    # Such a file that is short of a face, or has a bad one, says so.
    path.write_text("OFF\n4 2 0\n0 0 0 1 0 0\n1 1 0 0 1 0\n3 0 1 2\n")
    with pytest.raises(ValueError, match="declares 2 faces, the file holds 1"):
        read_mesh(path)
    path.write_text("OFF\n4 2 0\n0 0 0 1 0 0\n1 1 0 0 1 0\n3 0 1 2\n3 0 2 x\n")
    with pytest.raises(ValueError, match="face 1 is not a list of vertex indices"):
        read_mesh(path)


def test_read_off_with_face_colours_and_files_with_a_byte_order_mark(tmp_path):
    # A colour after a face's indices (the OFF format allows it) is not read.
    path = tmp_path / "coloured.off"
    path.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n"
                    "3 0 1 2 255 0 0\n3 1 3 2 0.5 0.5 0.5 1\n")
    np.testing.assert_array_equal(read_mesh(path)[1], [[0, 1, 2], [1, 3, 2]])
    # A UTF-8 byte-order mark (some Windows editors write one) is not text of the file.
    path = tmp_path / "marked.obj"
    path.write_bytes(b"\xef\xbb\xbfv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf -3 -2 -1\n")
    vertices, faces = read_mesh(path)
    np.testing.assert_array_equal(vertices[0], [0, 0, 0])
    np.testing.assert_array_equal(faces, [[1, 2, 3]])
    path = tmp_path / "marked.off"
    path.write_bytes(b"\xef\xbb\xbfOFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    np.testing.assert_array_equal(read_mesh(path)[1], [[0, 1, 2]])


def test_read_off_with_colours_normals_and_texture_coordinates(tmp_path):
    # Each vertex line holds its coordinates, then its normal (N), its colour (C,
    # with or without alpha) and its texture coordinates (ST).
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])
    normals = np.array([[0.0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0.6, 0.8]])
    colours = np.array([[255.0, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9]])
    faces = "3 0 1 2\n3 1 3 2 0 0 255\n"
    lines = {
        "COFF": [f"{v[0]} {v[1]} {v[2]} {c[0]:g} {c[1]:g} {c[2]:g} 255"
                 for v, c in zip(vertices, colours)],
        "NOFF": [" ".join(f"{x:g}" for x in (*v, *n)) for v, n in zip(vertices, normals)],
        "CNOFF": [" ".join(f"{x:g}" for x in (*v, *n, *c)) for v, n, c in
                  zip(vertices, normals, colours)],
        "STCOFF": [" ".join(f"{x:g}" for x in (*v, *c, 0.25, 0.75)) for v, c in
                   zip(vertices, colours)],
    }
    for header, rows in lines.items():
        path = tmp_path / f"{header}.off"
        path.write_text(f"{header}\n4 2 0\n" + "\n".join(rows) + "\n" + faces)
        mesh = read_mesh(path)
        np.testing.assert_array_equal(mesh.vertices, vertices)
        np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [1, 3, 2]])
        expected = {}
        if "N" in header:
            expected.update(zip(("nx", "ny", "nz"), normals.T))
        if "C" in header:
            expected.update(zip(("red", "green", "blue"), colours.T))
        assert sorted(mesh.values) == sorted(expected)
        for name, column in expected.items():
            np.testing.assert_array_equal(mesh.values[name], column)


def test_plain_off_with_a_colour_after_each_vertex(tmp_path):
    # Some writers put a colour on a plain OFF file's vertex lines: they were read
    # as coordinates, and the faces then failed.
    path = tmp_path / "coloured.off"
    path.write_text("OFF\n4 2 0\n0 0 0 255 0 0\n1 0 0 0 255 0\n0 1 0 0 0 255\n"
                    "1 1 0.5 9 9 9\n3 0 1 2\n3 1 3 2\n")
    vertices, faces = read_mesh(path)
    np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])
    np.testing.assert_array_equal(faces, [[0, 1, 2], [1, 3, 2]])
    path.write_text("OFF 3 1 0 0 0 0 1 0 0 0 1 0 3 0 1 2\n")  # all on one line
    np.testing.assert_array_equal(read_mesh(path)[1], [[0, 1, 2]])


def test_read_coloured_off_as_open3d_does(tmp_path):
    open3d = pytest.importorskip("open3d", exc_type=ImportError)
    path = tmp_path / "coloured.off"
    path.write_text("COFF\n4 2 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n"
                    "0 1 0 0 0 255 255\n1 1 0.5 9 9 9 255\n3 0 1 2\n3 1 3 2\n")
    theirs = open3d.io.read_triangle_mesh(str(path))
    vertices, faces = read_mesh(path)
    np.testing.assert_allclose(vertices, np.asarray(theirs.vertices))
    np.testing.assert_array_equal(faces, np.asarray(theirs.triangles))


def test_read_ply_with_open3d(tmp_path):
    open3d = pytest.importorskip("open3d", exc_type=ImportError)
    vertices = np.random.default_rng(0).normal(size=(6, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 0]])
    mesh = open3d.geometry.TriangleMesh(
        open3d.utility.Vector3dVector(vertices), open3d.utility.Vector3iVector(faces)
    )
    path = tmp_path / "mesh.ply"
    assert open3d.io.write_triangle_mesh(str(path), mesh)
    read_vertices, read_faces = read_mesh(path)
    np.testing.assert_allclose(read_vertices, vertices, rtol=1e-6)
    np.testing.assert_array_equal(read_faces, faces)


def test_read_ply_without_open3d(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)  # makes the import fail
    path = tmp_path / "mesh.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                    "property float y\nproperty float z\nproperty float u\n"
                    "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                    "0 0 0 1\n1 0 0 2\n0 1 0 3\n3 0 1 2\n")
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2]])
    np.testing.assert_array_equal(mesh.values["u"], [1, 2, 3])


def test_read_mesh_of_a_point_cloud_has_no_faces(tmp_path):
    path = tmp_path / "points.obj"
    path.write_text("v 0 0 0\nv 1 0 0\n")
    vertices, faces = mesh = read_mesh(path)
    assert vertices.shape == (2, 3) and faces.shape == (0, 3) and mesh.values == {}


@pytest.mark.parametrize(
    "name, text, error, match",
    [
        ("mesh.stl", "", ValueError, "unsupported mesh format"),
        ("bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", ValueError, r"face indices"),
        ("bad.obj", "v 0 0\n", ValueError, "3 coordinates .the file is truncated"),
        ("bad.obj", "# nothing\n", ValueError, "no vertices"),
        ("bad.obj", "v 0 0 x\n", ValueError, r"bad\.obj:1: could not read"),
        ("bad.obj", "v 0 0 0\nf 1 2 a\n", ValueError, r"bad\.obj:2: could not read"),
        ("bad.obj", "v 0 0 0\nv 1 0 0\nf 1 2\n", ValueError, "at least 3 vertices"),
        ("bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\nv 1 1 0\n", ValueError,
         r"bad\.obj:4: face index 0 .OBJ indices start at 1"),
        ("bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf -5 -3 -2\n", ValueError,
         r"bad\.obj:5: face index -5 counts back past the 4 vertices"),
        ("bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999999999999\n", ValueError,
         "face index is too large"),
        ("bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 99999999999999999999\n",
         ValueError, "face index is too large"),
        ("bad.obj", "v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ValueError, "NaN"),
        ("bad.off", "PLY\n", ValueError, "no OFF header"),
        ("bad.off", "4OFF\n3 1 0\n", ValueError, "unsupported OFF header '4OFF'"),
        ("bad.off", "COFF\n0 0 0\n", ValueError, "the file holds no vertices"),
        ("bad.off", "COFF\n3 1 0\n0 0 0 1 0 0\n", ValueError,
         "declares 3 vertices, the file holds 1"),
        ("bad.off", "COFF\n1 0 0\n0 0 0 1 0\n", ValueError,
         r"bad\.off:3: a COFF vertex needs at least 6 numbers"),
        ("bad.off", "NOFF\n1 0 0\n0 0 0 0 0 x\n", ValueError,
         "a NOFF vertex needs at least 6 numbers"),
        ("bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n", ValueError,
         "declares 3 vertices, the file holds 2"),
        ("bad.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", ValueError,
         "declares 2 faces, the file holds 1"),
        ("bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", ValueError,
         "declares 1 faces, the file holds 0"),
        ("bad.off", "OFF\n3\n", ValueError, "numbers of vertices, faces and edges"),
        ("bad.off", "OFF\n3 1\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", ValueError,
         "numbers of vertices, faces and edges"),
        ("bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 x\n3 0 1 2\n", ValueError,
         "not a number"),
        ("bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", ValueError,
         "face 0 has 2 vertices"),
    ],
)
def test_read_mesh_rejects(tmp_path, name, text, error, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(error, match=match):
        read_mesh(path)


def test_read_mesh_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such mesh file"):
        read_mesh(tmp_path / "absent.obj")


def _write_obj(path, vertices, faces):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_read_meshes_stacks_poses_and_accepts_reordered_faces(tmp_path, poses):
    faces = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6]])
    first = _write_obj(tmp_path / "a.obj", poses[0, :7], faces)
    # The same triangles in another order and winding are one connectivity.
    second = _write_obj(tmp_path / "b.obj", poses[1, :7], faces[::-1, ::-1])
    data = read_meshes([first, second])
    np.testing.assert_array_equal(data.vertices, poses[:2, :7])
    np.testing.assert_array_equal(data.faces, faces)
    assert list(data.names) == ["a", "b"]


def test_read_meshes_rejects(tmp_path, poses):
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    first = _write_obj(tmp_path / "a.obj", poses[0, :5], faces)
    fewer = _write_obj(tmp_path / "fewer.obj", poses[1, :4], [[0, 1, 2], [1, 2, 3]])
    other = _write_obj(tmp_path / "other.obj", poses[1, :5], [[0, 1, 2], [1, 3, 4]])
    with pytest.raises(ValueError, match="has 4 vertices"):
        read_meshes([first, fewer])
    with pytest.raises(ValueError, match="other triangles"):
        read_meshes([first, other])
    with pytest.raises(ValueError, match="is empty"):
        read_meshes([])
    with pytest.raises(TypeError, match="single path"):
        read_meshes(str(first))


def test_patch_around_takes_the_nearest_vertices():
    from skrpca import patch_around

    rng = np.random.default_rng(40)
    V = rng.normal(size=(200, 3))
    mask = patch_around(V, 7, fraction=0.1)
    assert mask.sum() == 20 and mask[7]
    distances = np.linalg.norm(V - V[7], axis=1)
    assert distances[mask].max() <= distances[~mask].min()
    assert patch_around(V, 0, fraction=1.0).all()
    # ceil(fraction * n) of the fraction written, whatever the product rounds to
    # (0.07 * 100 is 7.000000000000001 in float64).
    for fraction, count in [(0.07, 7), (0.14, 14), (0.29, 29), (0.071, 8), (0.001, 1)]:
        assert patch_around(V[:100], 0, fraction=fraction).sum() == count
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\]"):
        patch_around(V, 0, fraction=0.0)
    for value in (True, "0.5", None):
        with pytest.raises(TypeError, match=r"fraction must be a number in \(0, 1\]"):
            patch_around(V, 0, fraction=value)
    with pytest.raises(ValueError, match="center"):
        patch_around(V, 200)


def test_poses_to_samples_with_missing_vertices():
    V = np.arange(12.0).reshape(2, 2, 3)
    V[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN coordinates.*allow_missing=True"):
        poses_to_samples(V)
    X = poses_to_samples(V, allow_missing=True)
    assert np.isnan(X[3:, 0]).all() and not np.isnan(X[:3]).any()
    V[1, 1, 0] = np.inf
    with pytest.raises(ValueError, match="infinite coordinates"):
        poses_to_samples(V, allow_missing=True)


def test_read_meshes_of_point_clouds(tmp_path, poses):
    from skrpca import write_mesh

    paths = [write_mesh(tmp_path / f"p{i}.ply", pose, values=np.arange(len(pose)))
             for i, pose in enumerate(poses[:3])]
    data = read_meshes(paths)
    np.testing.assert_array_equal(data.vertices, poses[:3])
    assert data.faces.shape == (0, 3)


def test_functions_of_one_pose_say_so_of_other_shapes():
    from skrpca import patch_around

    pose = np.random.default_rng(0).normal(size=(50, 3))
    message = r"must be one pose, of shape \(n_vertices, 3\), got "
    with pytest.raises(ValueError, match=message + r"\(50, 2\)"):
        patch_around(pose[:, :2], 0, 0.1)
    with pytest.raises(ValueError, match=message + r"\(2, 50, 3\)"):
        patch_around(np.stack([pose, pose]), 0, 0.1)
    with pytest.raises(ValueError, match="reconstruction " + message + r"\(1, 50, 3\)"):
        relative_rms_error(pose, pose[None])
    with pytest.raises(ValueError, match="reference " + message + r"\(\)"):
        procrustes_align(pose[None], reference=1.0)
