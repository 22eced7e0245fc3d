"""Writing meshes and point clouds, read back by the package's reader, by trimesh and by hand;
reading PLY files of every encoding, and refusing cut or corrupt ones."""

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
    assert "property double error" in header
    np.testing.assert_array_equal(np.column_stack([vertices[c] for c in "xyz"]), V)
    np.testing.assert_array_equal(vertices["error"], values)
    assert np.all(faces["n"] == 3)
    np.testing.assert_array_equal(faces["f"], F)
    o3d = pytest.importorskip("open3d", exc_type=ImportError)
    mesh = o3d.io.read_triangle_mesh(str(path))
    np.testing.assert_allclose(np.asarray(mesh.vertices), V)
    np.testing.assert_array_equal(np.asarray(mesh.triangles), F)


def test_colours_in_ply_and_obj(sphere, tmp_path):
    V, F = sphere
    colours = np.linspace(0, 1, 3 * len(V)).reshape(-1, 3)
    _, vertices, _ = read_binary_ply(write_mesh(tmp_path / "c.ply", V, F, colors=colours))
    channels = ["red", "green", "blue"]
    np.testing.assert_array_equal(np.column_stack([vertices[c] for c in channels]),
                                  np.round(colours * 255))
    rgb = (np.arange(3 * len(V)) % 256).reshape(-1, 3)
    _, vertices, _ = read_binary_ply(write_mesh(tmp_path / "i.ply", V, F, colors=rgb))
    np.testing.assert_array_equal(np.column_stack([vertices[c] for c in channels]), rgb)
    path = write_mesh(tmp_path / "c.obj", V, F, colors=colours)
    rows = [line.split()[1:] for line in path.read_text().splitlines() if line.startswith("v ")]
    np.testing.assert_allclose(np.array(rows, dtype=float)[:, 3:],
                               np.round(colours * 255) / 255, atol=1e-6)
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, V)
    np.testing.assert_allclose(mesh.values["green"], np.round(colours[:, 1] * 255) / 255,
                               atol=1e-6)


def test_planar_vertices_get_a_zero_z(tmp_path):
    V = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    vertices, _ = read_mesh(write_mesh(tmp_path / "t.obj", V, [[0, 1, 2]]))
    np.testing.assert_array_equal(vertices, np.column_stack([V, np.zeros(3)]))


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(path="m.stl"), ValueError, "unsupported mesh format '.stl'"),
    (dict(values=np.zeros(5)), ValueError, r"values must have shape \(12,\)"),
    (dict(values=np.zeros((12, 0))), ValueError, r"values must have shape \(12,\)"),
    (dict(values=np.full(12, np.nan)), ValueError, "NaN or infinite"),
    (dict(colors=np.full((12, 3), 2.0)), ValueError, r"float colors must lie in \[0, 1\]"),
    (dict(colors=np.full((12, 3), 300)), ValueError, r"integer colors must lie in \[0, 255\]"),
    (dict(colors=np.zeros((12, 2))), ValueError, r"colors must have shape \(12, 3\)"),
    (dict(colors=np.array(["a"] * 36).reshape(12, 3)), TypeError, "colors must hold real"),
    (dict(values=np.array(["a"] * 12)), TypeError, "values must hold real numbers"),
    (dict(path="m.obj", values=np.zeros(12)), ValueError, "OBJ files cannot hold values"),
    (dict(path="m.off", values=np.zeros(12)), ValueError, "OFF files cannot hold values"),
    (dict(path="m.off", colors=np.zeros((12, 3))), ValueError, "OFF files are written without"),
    (dict(values=np.zeros(12), name="my value"), ValueError, "name must be a plain ASCII identifier"),
    (dict(values=np.zeros((12, 2)), name=["a"]), ValueError, "a sequence of 2 strings"),
    (dict(values=np.zeros((12, 2)), name=["a", "a"]), ValueError, "distinct property names"),
    (dict(values=np.zeros(12), name="red"), ValueError, "'red' is a coordinate or colour"),
    (dict(faces=None, vertices=np.full((3, 3), np.nan)), ValueError, "NaN or infinite"),
    (dict(faces=[[0, 1, 12]]), ValueError, "outside"),
])
def test_bad_input_is_refused(tmp_path, kwargs, error, match):
    V, F = make_icosphere(0)
    args = dict(path="m.ply", vertices=V, faces=F, values=None)
    args.update(kwargs)
    args["path"] = tmp_path / args["path"]
    with pytest.raises(error, match=match):
        write_mesh(args.pop("path"), args.pop("vertices"), args.pop("faces"), **args)


def test_a_refused_name_leaves_an_existing_file_as_it_was(sphere, tmp_path):
    V, F = sphere
    path = tmp_path / "kept.ply"
    write_mesh(path, V, F)
    before = path.read_bytes()
    with pytest.raises(ValueError, match="plain ASCII identifier"):
        write_mesh(path, V, F, values=np.zeros(len(V)), name="temp\u00e9rature")
    assert path.read_bytes() == before


def test_point_clouds_in_every_format(sphere, tmp_path):
    V, _ = sphere
    for faces in (None, np.zeros((0, 3), dtype=int)):
        for suffix in (".ply", ".obj", ".off"):
            mesh = read_mesh(write_mesh(tmp_path / f"points{suffix}", V, faces))
            np.testing.assert_array_equal(mesh.vertices, V)
            assert mesh.faces.shape == (0, 3)
    text = (tmp_path / "points.ply").read_bytes().split(b"end_header")[0].decode()
    assert "element face" not in text
    assert not any(line.startswith("f ") for line in (tmp_path / "points.obj").read_text()
                   .splitlines())
    assert (tmp_path / "points.off").read_text().splitlines()[1] == f"{len(V)} 0 0"


def test_off_round_trip_is_exact(sphere, tmp_path):
    V, F = sphere
    mesh = read_mesh(write_mesh(tmp_path / "sphere.off", V, F))
    np.testing.assert_array_equal(mesh.vertices, V)
    np.testing.assert_array_equal(mesh.faces, F)


def test_values_of_several_columns_are_named_properties(sphere, tmp_path):
    V, F = sphere
    values = np.random.default_rng(0).normal(size=(len(V), 3))  # not colours
    path = write_mesh(tmp_path / "v.ply", V, F, values, name="error")
    header, vertices, _ = read_binary_ply(path)
    assert [line for line in header if line.startswith("property double error")] == [
        f"property double error_{j}" for j in range(3)]
    assert not any("red" in line for line in header)
    mesh = read_mesh(path)
    assert list(mesh.values) == ["error_0", "error_1", "error_2"]
    for j in range(3):
        np.testing.assert_array_equal(mesh.values[f"error_{j}"], values[:, j])
    named = read_mesh(write_mesh(tmp_path / "n.ply", V, F, values[:, :2], name=["u", "v"]))
    np.testing.assert_array_equal(named.values["v"], values[:, 1])


def test_trimesh_reads_the_values_and_colours_back(sphere, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    V, F = sphere
    rng = np.random.default_rng(1)
    values = rng.normal(size=(len(V), 2))
    colors = rng.integers(0, 256, size=(len(V), 3))
    path = write_mesh(tmp_path / "m.ply", V, F, values, name=["error", "curvature"],
                      colors=colors)
    mesh = trimesh.load(path, process=False)
    np.testing.assert_array_equal(mesh.vertices, V)
    np.testing.assert_array_equal(mesh.faces, F)
    np.testing.assert_array_equal(mesh.visual.vertex_colors[:, :3], colors)
    raw = mesh.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["error"].ravel(), values[:, 0])
    np.testing.assert_array_equal(raw["curvature"].ravel(), values[:, 1])
    cloud = trimesh.load(write_mesh(tmp_path / "p.ply", V, None, values[:, 0]), process=False)
    assert isinstance(cloud, trimesh.PointCloud)
    np.testing.assert_array_equal(cloud.vertices, V)
    np.testing.assert_array_equal(
        cloud.metadata["_ply_raw"]["vertex"]["data"]["value"].ravel(), values[:, 0])
    for suffix in (".obj", ".off"):
        loaded = trimesh.load(write_mesh(tmp_path / f"m{suffix}", V, F), process=False)
        np.testing.assert_allclose(loaded.vertices, V, rtol=1e-15)
        np.testing.assert_array_equal(loaded.faces, F)
    obj_cloud = trimesh.load(write_mesh(tmp_path / "p.obj", V), process=False)
    np.testing.assert_allclose(obj_cloud.vertices, V, rtol=1e-15)


def _ply_header(fmt, n_vertices, n_faces, vertex_properties, face_list="uchar int"):
    lines = ["ply", f"format {fmt} 1.0", "comment made by hand", f"element vertex {n_vertices}"]
    lines += [f"property {kind} {name}" for name, kind in vertex_properties]
    lines += [f"element face {n_faces}", f"property list {face_list} vertex_indices",
              "end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


POLYGONS = [[0, 1, 2, 3], [1, 2, 4]]  # a quad and a triangle
FANS = [[0, 1, 2], [0, 2, 3], [1, 2, 4]]


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_reader_against_files_written_by_hand(tmp_path, fmt):
    rng = np.random.default_rng(2)
    V = rng.normal(size=(5, 3))
    quality = rng.normal(size=5).astype(np.float32)
    labels = np.arange(5, dtype=np.int16) - 2
    properties = [("x", "double"), ("y", "double"), ("z", "double"),
                  ("quality", "float"), ("label", "short")]
    data = _ply_header(fmt, 5, len(POLYGONS), properties, face_list="uchar uint")
    if fmt == "ascii":
        rows = [f"{x!r} {y!r} {z!r} {q!r} {label}" for (x, y, z), q, label in
                zip(V.tolist(), quality.tolist(), labels.tolist())]
        rows += [" ".join(map(str, [len(p)] + p)) for p in POLYGONS]
        data += ("\n".join(rows) + "\n").encode()
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        table = np.empty(5, dtype=[("x", order + "f8"), ("y", order + "f8"),
                                   ("z", order + "f8"), ("q", order + "f4"),
                                   ("label", order + "i2")])
        table["x"], table["y"], table["z"] = V.T
        table["q"], table["label"] = quality, labels
        data += table.tobytes()
        for polygon in POLYGONS:
            data += np.array([len(polygon)], "u1").tobytes()
            data += np.array(polygon, order + "u4").tobytes()
    path = tmp_path / "hand.ply"
    path.write_bytes(data)
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, V)
    np.testing.assert_array_equal(mesh.faces, FANS)
    assert list(mesh.values) == ["quality", "label"]
    np.testing.assert_array_equal(mesh.values["quality"], quality.astype(np.float64))
    np.testing.assert_array_equal(mesh.values["label"], labels)


def test_ply_reader_skips_other_elements(tmp_path):
    V = np.eye(3)
    text = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nelement edge 1\nproperty int vertex1\nproperty int vertex2\n"
            "element face 1\nproperty list uchar int vertex_index\nend_header\n"
            "1 0 0\n0 1 0\n0 0 1\n0 1\n3 0 1 2\n")
    path = tmp_path / "edges.ply"
    path.write_text(text)
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, V)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2]])


@pytest.fixture(scope="module")
def ply_files(sphere, tmp_path_factory):
    """The sphere as binary and ASCII PLY (the latter written by hand)."""
    V, F = sphere
    folder = tmp_path_factory.mktemp("ply")
    binary = write_mesh(folder / "b.ply", V, F).read_bytes()
    rows = [f"{x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    rows += [f"3 {a} {b} {c}" for a, b, c in F.tolist()]
    ascii_ = _ply_header("ascii", len(V), len(F), [("x", "double"), ("y", "double"),
                                                   ("z", "double")])
    ascii_ += ("\n".join(rows) + "\n").encode()
    return binary, ascii_


@pytest.mark.parametrize("where", ["header", "vertices", "faces", "last face"])
@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_ply_cut_short_is_an_error_that_says_so(ply_files, tmp_path, where, encoding):
    data = ply_files[encoding == "ascii"]
    body = data.index(b"end_header") + len(b"end_header\n")
    n_vertices = 162
    if encoding == "binary":
        end_vertices = body + 24 * n_vertices
    else:
        end_vertices = body + len(b"\n".join(data[body:].split(b"\n")[:n_vertices]))
    cut = {"header": body // 2, "vertices": (body + end_vertices) // 2,
           "faces": (end_vertices + len(data)) // 2,
           "last face": data.rindex(b" ") + 1}[where]  # its last index lost
    path = tmp_path / "cut.ply"
    path.write_bytes(data[:cut])
    match = "no 'end_header'" if where == "header" else "truncated"
    with pytest.raises(ValueError, match=match):
        read_mesh(path)


@pytest.mark.parametrize("content, match", [
    (np.random.default_rng(3).bytes(4000), "not a PLY file"),
    (b"this is a text file\nnamed like a mesh\n", "not a PLY file"),
    (b"", "not a PLY file"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n",
     "x, y and z"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n0 0 zero\n", "not a number"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
     b"end_header\n0 0 0\n3 0 1 2\n", "face indices must lie in"),
    (b"ply\nformat binary_middle_endian 1.0\nend_header\n", "unknown PLY format"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n",
     "unknown PLY type 'quad'"),
    (b"ply\nformat ascii 1.0\nelement vertex -1\nend_header\n", "bad element count"),
    (b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", "no vertex element"),
    (b"ply\nelement vertex 0\nend_header\n", "no 'format' line"),
    (b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n", "no vertices"),
    (b"ply\nformat ascii 1.0\nbogus line\nend_header\n", "not valid PLY: 'bogus line'"),
    (b"ply\nformat ascii 1.0\xff\nend_header\n", "not ASCII"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n0 0 0 1\n0 0\n", "do not all have 3 numbers"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
     b"property float z\nelement face 1\nproperty list uchar float vertex_indices\n"
     b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1.7 2\n", "vertex index that is not an integer"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
     b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
     b"end_header\n0 0 0\n1 0 0\n0 1 0\n3.9 0 1 2\n", "list length that is not an integer"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\n"
     b"property float z\nend_header\n0 0 0\n", "two properties named 'x'"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
     b"property float z\nelement face 1\nproperty int vertex_indices\n"
     b"end_header\n0 0 0\n1 0 0\n0 1 0\n2\n", "not a list property"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
     b"property float z\nelement face 1\nproperty list char int vertex_indices\n"
     b"end_header\n0 0 0\n1 0 0\n0 1 0\n-3 0 1 2\n", "negative list length .-3."),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
     b"property float y\nproperty float z\nelement face 1\n"
     b"property list char int vertex_indices\nend_header\n" + bytes(36)
     + b"\xfd" + bytes(12), "face 0 has a negative list length .-3."),
    *[(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
       b"property float y\nproperty float z\nelement face 1\n"
       b"property list float int vertex_indices\nend_header\n" + bytes(36)
       + np.array([count], "<f4").tobytes() + bytes(12),
       f"face 0 has a list length that is not an integer .{count:g}.")
      for count in (np.inf, np.nan, 3.5)],
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
     b"property float z\nelement tristrips 1\nproperty list int int vertex_indices\n"
     b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "stored as triangle strips"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"property list uchar float z\nend_header\n0 0 1 0\n",
     r"scalar x, y and z properties; it has \['x', 'y', 'z'\]"),
])
def test_corrupt_ply_is_an_error_that_says_so(tmp_path, content, match):
    path = tmp_path / "corrupt.ply"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=match):
        read_mesh(path)


@pytest.mark.parametrize("suffix", [".obj", ".off"])
def test_random_bytes_in_obj_and_off_are_refused(tmp_path, suffix):
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(4).bytes(4000))
    with pytest.raises(ValueError, match="no vertices|not an OFF file|could not read"):
        read_mesh(path)


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.9, 0.999])
def test_cut_off_files_are_errors_that_say_so(sphere, tmp_path, fraction):
    V, F = sphere
    data = write_mesh(tmp_path / "whole.off", V, F).read_bytes()
    path = tmp_path / "cut.off"
    cut = int(fraction * len(data))
    while data[cut - 1:cut] in (b"\n", b" "):  # cut inside a number
        cut -= 1
    path.write_bytes(data[:cut])
    with pytest.raises(ValueError, match="truncated OFF file"):
        read_mesh(path)


@pytest.mark.parametrize("fraction", [0.3, 0.9, 0.999])
def test_obj_cut_inside_a_line_is_an_error_that_says_so(sphere, tmp_path, fraction):
    V, F = sphere
    text = write_mesh(tmp_path / "whole.obj", V, F).read_text()
    cut = int(fraction * len(text))
    # Cut right after a space: the last line loses its last number.
    cut = text.rindex(" ", 0, cut) + 1
    path = tmp_path / "cut.obj"
    path.write_text(text[:cut])
    with pytest.raises(ValueError, match="truncated or malformed"):
        read_mesh(path)


def test_ply_header_with_windows_line_ends_and_a_misleading_comment(tmp_path):
    text = ("ply\r\nformat ascii 1.0\r\ncomment no end_header here\r\nelement vertex 3\r\n"
            "property float x\r\nproperty float y\r\nproperty float z\r\n"
            "element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n"
            "0 0 0\r\n1 0 0\r\n0 1 0\r\n3 0 1 2\r\n")
    path = tmp_path / "crlf.ply"
    path.write_bytes(text.encode())
    vertices, faces = read_mesh(path)
    np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(faces, [[0, 1, 2]])


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_with_old_mac_line_ends_and_a_vertex_list(tmp_path, fmt):
    # Lines ended by CR alone; and a list property of the vertices (texture
    # coordinates), which is not a value on them and is skipped.
    lines = ["ply", f"format {fmt} 1.0", "element vertex 3", "property float x",
             "property float y", "property float z", "property list uchar float texcoord",
             "property float quality", "element face 1",
             "property list uchar int vertex_indices", "end_header"]
    data = "\r".join(lines).encode() + b"\r"
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)
    if fmt == "ascii":
        data += b"0 0 0 2 0.5 0.5 7\r1 0 0 2 1 0 8\r0 1 0 2 0 1 9\r3 0 1 2\r"
    else:
        for row, quality in zip(V, (7, 8, 9)):
            data += (row.tobytes() + b"\x02" + np.zeros(2, "<f4").tobytes()
                     + np.float32(quality).tobytes())
        data += b"\x03" + np.arange(3, dtype="<i4").tobytes()
    path = tmp_path / "cr.ply"
    path.write_bytes(data)
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, V)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2]])
    assert list(mesh.values) == ["quality"]
    np.testing.assert_array_equal(mesh.values["quality"], [7, 8, 9])


@pytest.mark.parametrize("encoding", ["utf-8", "latin-1"])
def test_ply_comments_in_any_encoding(tmp_path, encoding):
    # A comment or obj_info line is free text (trimesh and open3d read these files).
    text = ("ply\nformat binary_little_endian 1.0\ncomment auteur: René Ørsted\n"
            "obj_info scanné\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nend_header\n")
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.5]], dtype="<f4")
    path = tmp_path / "accents.ply"
    path.write_bytes(text.encode(encoding) + vertices.tobytes())
    np.testing.assert_array_equal(read_mesh(path).vertices, vertices)
