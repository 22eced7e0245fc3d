"""Pose sets: the shipped horses and the synthetic articulated shape."""

import warnings

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from skrpca.datasets import (
    _loaders,
    load_sumner_horse,
    load_tosca_horse,
    make_articulated,
    make_icosphere,
)


def edge_counts(faces):
    """Undirected edges with the number of faces on each, and directed-edge multiplicities."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, undirected_counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    _, directed_counts = np.unique(directed, axis=0, return_counts=True)
    return undirected_counts, directed_counts


def n_components(faces, n_vertices):
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), edges.T), shape=(n_vertices, n_vertices))
    return connected_components(graph, directed=False)[0]


def vertex_links_are_cycles(faces, n_vertices):
    """Every vertex's link (the edges opposite it) is one closed cycle: no pinched vertex."""
    for v in range(n_vertices):
        rows = faces[np.any(faces == v, axis=1)]
        link = [tuple(np.roll(r, -int(np.flatnonzero(r == v)[0]))[1:]) for r in rows]
        successor = dict(link)
        if len(successor) != len(link):
            return False
        start = link[0][0]
        current, steps = successor[start], 1
        while current != start and current in successor and steps <= len(link):
            current, steps = successor[current], steps + 1
        if current != start or steps != len(link):
            return False
    return True


def corner_angles(vertices, faces):
    corners = vertices[faces]
    angles = []
    for k in range(3):
        a = corners[:, (k + 1) % 3] - corners[:, k]
        b = corners[:, (k + 2) % 3] - corners[:, k]
        cosine = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        angles.append(np.degrees(np.arccos(np.clip(cosine, -1, 1))))
    return np.concatenate(angles)


def signed_volume(vertices, faces):
    corners = vertices[faces]
    return np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6


# --- shipped data ------------------------------------------------------------------------


def test_tosca_horse():
    horse = load_tosca_horse()
    assert horse.vertices.shape == (8, 19248, 3) and horse.vertices.dtype == np.float64
    assert horse.faces.shape == (38492, 3)
    assert horse.names.tolist() == [
        "horse0", "horse5", "horse6", "horse7", "horse10", "horse14", "horse15", "horse17"
    ]
    assert "TOSCA" in horse.DESCR and "Bronstein" in horse.DESCR
    # Every vertex used, and watertight: each edge on exactly two triangles.
    assert np.array_equal(np.unique(horse.faces), np.arange(19248))
    undirected, _ = edge_counts(horse.faces)
    assert np.all(undirected == 2)


def test_sumner_horse():
    horse = load_sumner_horse()
    assert horse.vertices.shape == (35, 8431, 3)
    assert horse.faces.shape == (16843, 3)
    assert horse.names[0] == "reference-horse-poses"
    assert sum(name.startswith("gallop-") for name in horse.names) == 24
    assert "Sumner" in horse.DESCR
    assert np.array_equal(np.unique(horse.faces), np.arange(8431))
    undirected, _ = edge_counts(horse.faces)
    assert np.sum(undirected == 1) == 3 + 16  # the two boundary loops


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "no faces",
                                    "faces out of range", "complex vertices",
                                    "fractional faces", "one array"])
def test_a_corrupt_data_file_says_so(monkeypatch, tmp_path, damage):
    good = _loaders._data_file("tosca").read_bytes()
    path = tmp_path / "damaged.npz"
    if damage == "truncated":
        path.write_bytes(good[:len(good) // 2])
    elif damage == "garbage":
        path.write_bytes(b"not an archive at all" * 100)
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "one array":  # a .npy, not an archive
        with path.open("wb") as stream:
            np.save(stream, np.zeros((2, 3, 3)))
    else:
        data = dict(np.load(_loaders._data_file("tosca")))
        if damage == "no faces":
            del data["faces"]
        elif damage == "complex vertices":
            data["vertices"] = data["vertices"] + 1j
        elif damage == "fractional faces":
            data["faces"] = data["faces"] + 0.5
        else:
            data["faces"] = data["faces"] + 10**6
        np.savez(path, **data)
    monkeypatch.setattr(_loaders, "_data_file", lambda name: path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy warning of a cast on the way
        with pytest.raises(ValueError, match="pose set's file .* is corrupt: .* Reinstall "
                                             "skrpca"):
            load_tosca_horse()


def test_missing_data_file_says_what_to_do(monkeypatch, tmp_path):
    monkeypatch.setattr(_loaders, "_data_file", lambda name: tmp_path / "absent.npz")
    assert not _loaders._is_available("tosca")
    with pytest.raises(FileNotFoundError, match="make_articulated"):
        load_tosca_horse()


# --- synthetic ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shape():
    return make_articulated(n_poses=6, resolution=3, random_state=0)


def test_deterministic_per_seed(shape):
    again = make_articulated(n_poses=6, resolution=3, random_state=0)
    np.testing.assert_array_equal(again.vertices, shape.vertices)
    np.testing.assert_array_equal(again.faces, shape.faces)
    other = make_articulated(n_poses=6, resolution=3, random_state=1)
    assert not np.allclose(other.vertices[1:], shape.vertices[1:])


def test_one_connectivity_for_all_seeds_and_poses(shape):
    # The triangles depend on the resolution only, not on the seed or the angles.
    for kwargs in ({"random_state": 5}, {"random_state": 0, "max_angle": 10.0}):
        other = make_articulated(n_poses=2, resolution=3, **kwargs)
        np.testing.assert_array_equal(other.faces, shape.faces)
    assert shape.vertices.shape[1] == len(shape.rest_vertices)


def test_closed_oriented_two_manifold_of_genus_zero(shape):
    faces, n_vertices = shape.faces, shape.vertices.shape[1]
    undirected, directed = edge_counts(faces)
    assert np.all(undirected == 2)  # closed, no non-manifold edge
    assert np.all(directed == 1)  # consistently oriented
    assert np.array_equal(np.unique(faces), np.arange(n_vertices))
    assert n_components(faces, n_vertices) == 1
    assert n_vertices - len(undirected) + len(faces) == 2  # Euler characteristic: genus 0
    assert vertex_links_are_cycles(faces, n_vertices)
    assert signed_volume(shape.rest_vertices, faces) > 0  # normals point outward


def test_triangle_quality(shape):
    rest = corner_angles(shape.rest_vertices, shape.faces)
    assert rest.min() > 20 and rest.max() < 110
    posed = np.concatenate([corner_angles(pose, shape.faces) for pose in shape.vertices])
    assert posed.min() > 10 and posed.max() < 150


def test_rest_pose_and_skinning_structure(shape):
    assert shape.names.tolist() == ["rest"] + [f"pose-{p}" for p in range(1, 6)]
    np.testing.assert_array_equal(shape.vertices[0], shape.rest_vertices)
    np.testing.assert_array_equal(shape.joint_rotations[0], 0.0)
    weights = shape.skinning_weights
    assert weights.shape == (len(shape.rest_vertices), len(shape.bone_names))
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    assert weights.min() >= 0
    # The body is the root: vertices skinned to it alone do not move.
    body = weights[:, 0] == 1.0
    assert body.sum() > 0.3 * len(body)
    np.testing.assert_allclose(shape.vertices[:, body], shape.vertices[[0]][:, body].repeat(6, 0))
    # A bone moves rigidly: distances between vertices skinned to it alone are kept.
    head = weights[:, shape.bone_names.index("head")] == 1.0
    points = shape.vertices[:, head]
    distances = np.linalg.norm(points[:, :1] - points, axis=2)
    np.testing.assert_allclose(distances, distances[[0]].repeat(6, 0), atol=1e-12)
    assert not np.allclose(points[1], points[0])  # and the head does move


def test_feet_on_the_ground_and_size():
    rest = make_articulated(n_poses=1, resolution=4, random_state=0, detail=0.0).vertices[0]
    assert rest[:, 2].min() == pytest.approx(0.0)
    extent = rest.max(axis=0) - rest.min(axis=0)
    assert 8 < extent[0] < 9.5 and 1.8 < extent[1] < 2.2 and 7.5 < extent[2] < 8.5


def test_zero_angle_and_detail_options():
    still = make_articulated(n_poses=3, resolution=3, max_angle=0.0, random_state=0)
    np.testing.assert_array_equal(still.vertices, np.repeat(still.vertices[:1], 3, axis=0))
    smooth = make_articulated(n_poses=1, resolution=3, detail=0.0, random_state=0)
    bumpy = make_articulated(n_poses=1, resolution=3, detail=0.05, random_state=0)
    # Up to the re-centring (a translation), the detail is a displacement of at most
    # detail * 6 / sqrt(3) (six unit sines, scaled by 1 / sqrt(3)).
    difference = bumpy.rest_vertices - smooth.rest_vertices
    offset = np.linalg.norm(difference - difference.mean(axis=0), axis=1)
    assert 0.01 < offset.max() <= 0.05 * 6 / np.sqrt(3) * 1.05
    random_first = make_articulated(n_poses=2, resolution=3, include_rest=False, random_state=0)
    assert random_first.names[0] == "pose-0"
    assert np.abs(random_first.joint_rotations[0]).max() > 0


def test_size_grows_with_resolution():
    sizes = [make_articulated(1, resolution=r, random_state=0).vertices.shape[1] for r in (3, 6)]
    assert 3.5 < sizes[1] / sizes[0] < 4.5


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"n_poses": 0}, ValueError, "n_poses must be >= 1"),
        ({"n_poses": 2.5}, TypeError, "n_poses must be an integer"),
        ({"resolution": 2}, ValueError, "resolution must be >= 3"),
        ({"max_angle": -1.0}, ValueError, "max_angle must be finite and >= 0"),
        ({"detail": float("nan")}, ValueError, "detail must be finite"),
        ({"detail": "high"}, TypeError, "detail must be a real number"),
        ({"include_rest": "no"}, TypeError, "include_rest must be True or False"),
    ],
)
def test_make_articulated_rejects(kwargs, error, match):
    with pytest.raises(error, match=match):
        make_articulated(**kwargs)


# --- make_icosphere ------------------------------------------------------------------
@pytest.mark.parametrize("level", [0, 1, 3])
def test_icosphere_is_a_closed_outward_sphere(level):
    V, F = make_icosphere(level)
    assert len(V) == 10 * 4**level + 2 and len(F) == 20 * 4**level
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0)
    # Euler characteristic 2 and every edge shared by exactly two faces.
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2) and len(V) - len(counts) + len(F) == 2
    # Outward orientation: positive signed volume (divergence theorem).
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0


def test_icosphere_bumps_are_seeded_and_radial():
    V, _ = make_icosphere(2)
    B1, _ = make_icosphere(2, bumps=0.2, random_state=3)
    B2, _ = make_icosphere(2, bumps=0.2, random_state=3)
    np.testing.assert_array_equal(B1, B2)
    radius = np.linalg.norm(B1, axis=1)
    np.testing.assert_allclose(B1 / radius[:, None], V, atol=1e-12)
    assert 0.8 <= radius.min() < radius.max() <= 1.2


@pytest.mark.parametrize("kwargs, error, match", [
    ({"level": 10}, ValueError, "level must be <= 9"),
    ({"level": 1.5}, TypeError, "level must be an integer"),
    ({"level": 1, "bumps": 1.0}, ValueError, r"bumps must be in \[0, 1\)"),
    ({"level": 1, "bumps": np.nan}, ValueError, r"bumps must be in \[0, 1\)"),
    ({"level": 1, "bumps": "0.1"}, TypeError, "bumps must be a real number"),
    ({"level": 1, "bumps": None}, TypeError, "bumps must be a real number"),
])
def test_icosphere_rejects(kwargs, error, match):
    with pytest.raises(error, match=match):
        make_icosphere(**kwargs)
