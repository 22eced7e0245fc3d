"""Writing meshes, read back by the package's reader, by open3d and by hand."""

import numpy as np
import pytest

from skrpca import read_mesh, write_mesh
from skrpca.datasets import make_icosphere


@pytest.fixture(scope="module")
def sphere():
    return make_icosphere(2, bumps=0.1, random_state=0)


def read_binary_ply(path):
    """A minimal reader for the files written here: header, vertex rows, face rows."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n_vertices = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    n_faces = int(next(h for h in header if h.startswith("element face")).split()[-1])
    types = {"double": "<f8", "float": "<f4", "uchar": "u1"}
    fields = []
    for line in header[header.index(f"element vertex {n_vertices}") + 1:]:
        if not line.startswith("property ") or "list" in line:
            break
        _, kind, name = line.split()
        fields.append((name, types[kind]))
    vertices = np.frombuffer(data, dtype=fields, count=n_vertices, offset=end)
    faces = np.frombuffer(data, dtype=[("n", "u1"), ("f", "<i4", (3,))], count=n_faces,
                          offset=end + vertices.nbytes)
    return header, vertices, faces


def test_obj_round_trip_is_exact(sphere, tmp_path):
    V, F = sphere
    path = write_mesh(tmp_path / "sphere.obj", V, F)
    vertices, faces = read_mesh(path)
    np.testing.assert_array_equal(vertices, V)
    np.testing.assert_array_equal(faces, F)


def test_ply_holds_coordinates_and_a_scalar_per_vertex(sphere, tmp_path):
    V, F = sphere
    values = np.linalg.norm(V, axis=1)
    path = write_mesh(tmp_path / "sphere.ply", V, F, values, name="error")
    header, vertices, faces = read_binary_ply(path)
    assert "property float error" in header
    np.testing.assert_array_equal(np.column_stack([vertices[c] for c in "xyz"]), V)
    np.testing.assert_allclose(vertices["error"], values, rtol=1e-7)
    assert np.all(faces["n"] == 3)
    np.testing.assert_array_equal(faces["f"], F)
    o3d = pytest.importorskip("open3d")
    mesh = o3d.io.read_triangle_mesh(str(path))
    np.testing.assert_allclose(np.asarray(mesh.vertices), V)
    np.testing.assert_array_equal(np.asarray(mesh.triangles), F)


def test_colours_in_ply_and_obj(sphere, tmp_path):
    V, F = sphere
    colours = np.linspace(0, 1, 3 * len(V)).reshape(-1, 3)
    _, vertices, _ = read_binary_ply(write_mesh(tmp_path / "c.ply", V, F, colours))
    np.testing.assert_array_equal(vertices["red"], np.round(colours[:, 0] * 255))
    rgb = (np.arange(3 * len(V)) % 256).reshape(-1, 3)
    _, vertices, _ = read_binary_ply(write_mesh(tmp_path / "i.ply", V, F, rgb))
    np.testing.assert_array_equal(vertices["blue"], rgb[:, 2])
    path = write_mesh(tmp_path / "c.obj", V, F, colours)
    rows = [line.split()[1:] for line in path.read_text().splitlines() if line.startswith("v ")]
    np.testing.assert_allclose(np.array(rows, dtype=float)[:, 3:],
                               np.round(colours * 255) / 255, atol=1e-6)
    np.testing.assert_array_equal(read_mesh(path)[0], V)


def test_planar_vertices_get_a_zero_z(tmp_path):
    V = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    vertices, _ = read_mesh(write_mesh(tmp_path / "t.obj", V, [[0, 1, 2]]))
    np.testing.assert_array_equal(vertices, np.column_stack([V, np.zeros(3)]))


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(path="m.stl"), ValueError, "unsupported mesh format '.stl'"),
    (dict(values=np.zeros(5)), ValueError, r"values must have shape \(12,\)"),
    (dict(values=np.full(12, np.nan)), ValueError, "NaN or infinite"),
    (dict(values=np.full((12, 3), 2.0)), ValueError, r"float colours must lie in \[0, 1\]"),
    (dict(values=np.full((12, 3), 300)), ValueError, r"integer colours must lie in \[0, 255\]"),
    (dict(values=np.array(["a"] * 12)), TypeError, "values must hold real numbers"),
    (dict(path="m.obj", values=np.zeros(12)), ValueError, "OBJ files cannot hold a scalar"),
    (dict(name="my value"), ValueError, "name must be a plain identifier"),
    (dict(faces=[[0, 1, 12]]), ValueError, "outside"),
])
def test_bad_input_is_refused(tmp_path, kwargs, error, match):
    V, F = make_icosphere(0)
    args = dict(path="m.ply", vertices=V, faces=F, values=None)
    args.update(kwargs)
    args["path"] = tmp_path / args["path"]
    with pytest.raises(error, match=match):
        write_mesh(args.pop("path"), args.pop("vertices"), args.pop("faces"), **args)
