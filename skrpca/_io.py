"""Writing meshes and point clouds with per-vertex values; reading PLY files."""

import os
import re
from pathlib import Path

import numpy as np

from ._validation import check_points, check_vertices_faces

__all__ = ["write_mesh"]

_SUFFIXES = (".ply", ".obj", ".off")

# PLY scalar types, by both their old and their sized names.
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FACE_LISTS = ("vertex_indices", "vertex_index")


# --- writing ---------------------------------------------------------------------


def _check_names(name, n_columns):
    """The property names of ``n_columns`` columns of values."""
    if isinstance(name, str):
        names = [name] if n_columns == 1 else [f"{name}_{j}" for j in range(n_columns)]
    else:
        names = list(name)
        if len(names) != n_columns or not all(isinstance(n, str) for n in names):
            raise ValueError(
                f"name must be a string or a sequence of {n_columns} strings, one per column "
                f"of values, got {name!r}."
            )
    for item in names:
        if not (item.isascii() and item.isidentifier()):
            raise ValueError(
                f"name must be a plain ASCII identifier (letters, digits and _, as a PLY "
                f"header holds), got {item!r}.")
    reserved = {"x", "y", "z", "red", "green", "blue", "alpha"}.intersection(names)
    if reserved:
        raise ValueError(
            f"name {sorted(reserved)[0]!r} is a coordinate or colour property; choose another."
        )
    if len(set(names)) != len(names):
        raise ValueError(f"name must give distinct property names, got {names}.")
    return names


def _check_values(values, n_vertices):
    """``values`` as a float64 (n_vertices, n_columns) array."""
    array = np.asarray(values)
    if array.dtype == object or not (np.issubdtype(array.dtype, np.number)
                                     or array.dtype == bool) or np.iscomplexobj(array):
        raise TypeError(f"values must hold real numbers, got dtype {array.dtype}.")
    if array.ndim not in (1, 2) or array.shape[0] != n_vertices or (
            array.ndim == 2 and array.shape[1] == 0):
        raise ValueError(
            f"values must have shape ({n_vertices},) (one value per vertex) or "
            f"({n_vertices}, n_columns), got {array.shape}."
        )
    array = array.astype(np.float64).reshape(n_vertices, -1)
    if not np.all(np.isfinite(array)):
        raise ValueError("values has NaN or infinite entries.")
    return array


def _check_colors(colors, n_vertices):
    """``colors`` as a uint8 (n_vertices, 3 or 4) array."""
    array = np.asarray(colors)
    if array.dtype == object or not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(
            array):
        raise TypeError(f"colors must hold real numbers, got dtype {array.dtype}.")
    if array.ndim != 2 or array.shape[0] != n_vertices or array.shape[1] not in (3, 4):
        raise ValueError(
            f"colors must have shape ({n_vertices}, 3) or ({n_vertices}, 4) (RGB or RGBA per "
            f"vertex), got {array.shape}."
        )
    if np.issubdtype(array.dtype, np.floating):
        if not np.all(np.isfinite(array)) or array.min() < 0 or array.max() > 1:
            raise ValueError("float colors must lie in [0, 1].")
        array = np.round(array * 255)
    elif array.min() < 0 or array.max() > 255:
        raise ValueError("integer colors must lie in [0, 255].")
    return array.astype(np.uint8)


def write_mesh(path, vertices, faces=None, values=None, *, name="value", colors=None):
    """Write a triangle mesh or a point cloud, optionally with values per vertex.

    PLY files are binary (little endian), with ``double`` coordinates, so that
    :func:`read_mesh` gives back the same vertices; each column of ``values``
    is a ``double`` vertex property (ParaView and MeshLab colour by it,
    :func:`read_mesh` returns it in ``values``), colors are ``uchar`` ``red``,
    ``green``, ``blue`` (and ``alpha``) properties. OBJ files are text, with
    colors as the common ``v x y z r g b`` extension; OFF files are text and
    hold coordinates and faces only. Neither holds other values. Without
    faces the file is a point cloud: a PLY file with no face element, an OBJ
    or OFF file with no faces. trimesh reads the values of a PLY file into
    ``mesh.metadata["_ply_raw"]["vertex"]["data"]``, and its colors as
    vertex colors.

    Parameters
    ----------
    path : str or path-like
        A ``.ply``, ``.obj`` or ``.off`` file (overwritten).
    vertices : array-like of shape (n_vertices, 3)
        Vertex or point coordinates.
    faces : array-like of shape (n_faces, 3) or None, default=None
        Triangles (vertex indices); ``None`` or an empty array for a point
        cloud.
    values : array-like of shape (n_vertices,) or (n_vertices, n_columns), default=None
        Values per vertex (an error, a function on the surface, several
        functions), written as PLY properties; never taken for colors.
    name : str or sequence of str, default="value"
        The property names of the columns of ``values``: one string is the
        name of a single column and the stem of several (``name_0``,
        ``name_1``, ...); a sequence gives one name per column.
    colors : array-like of shape (n_vertices, 3 or 4), default=None
        A color per vertex: floats in ``[0, 1]`` or integers in ``[0, 255]``
        (PLY and OBJ).

    Returns
    -------
    path : pathlib.Path
        The file written.

    See Also
    --------
    read_mesh : Read OBJ, OFF and PLY meshes and point clouds.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> from skrpca import read_mesh, write_mesh
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> path = write_mesh(os.path.join(tempfile.mkdtemp(), "t.obj"), V, [[0, 1, 2]])
    >>> vertices, faces = read_mesh(path)
    >>> bool(np.array_equal(vertices, V)), faces.tolist()
    (True, [[0, 1, 2]])

    A point cloud with two values per point:

    >>> path = write_mesh(os.path.join(tempfile.mkdtemp(), "p.ply"), V,
    ...                   values=np.eye(3)[:, :2], name=["a", "b"])
    >>> mesh = read_mesh(path)
    >>> mesh.faces.shape, sorted(mesh.values), mesh.values["b"].tolist()
    ((0, 3), ['a', 'b'], [0.0, 1.0, 0.0])
    """
    path = Path(os.fspath(path))
    suffix = path.suffix.lower()
    if suffix not in _SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format {suffix!r}; use .ply, .obj or .off.")
    if faces is None or (np.ndim(faces) > 0 and np.size(faces) == 0):
        V = np.asarray(vertices)
        if V.ndim == 2 and V.shape[1] == 2:
            V = np.column_stack([V, np.zeros(len(V))])
        V, F = check_points(V), np.zeros((0, 3), dtype=np.intp)
    else:
        V, F = check_vertices_faces(vertices, faces)
    names = None
    if values is not None:
        values = _check_values(values, len(V))
        names = _check_names(name, values.shape[1])
    if colors is not None:
        colors = _check_colors(colors, len(V))
    if suffix != ".ply" and values is not None:
        raise ValueError(f"{suffix[1:].upper()} files cannot hold values per vertex; write a "
                         ".ply file, or pass colors=.")
    if suffix == ".off" and colors is not None:
        raise ValueError("OFF files are written without colors; write a .ply or .obj file.")
    if suffix == ".obj":
        _write_obj(path, V, F, colors)
    elif suffix == ".off":
        _write_off(path, V, F)
    else:
        _write_ply(path, V, F, values, names, colors)
    return path


def _write_obj(path, V, F, colors):
    with open(path, "w") as stream:
        if colors is None:
            np.savetxt(stream, V, fmt="v %.17g %.17g %.17g")
        else:
            rows = np.column_stack([V, colors[:, :3] / 255.0])
            np.savetxt(stream, rows, fmt="v %.17g %.17g %.17g %.6g %.6g %.6g")
        if len(F):
            np.savetxt(stream, F + 1, fmt="f %d %d %d")


def _write_off(path, V, F):
    with open(path, "w") as stream:
        stream.write(f"OFF\n{len(V)} {len(F)} 0\n")
        np.savetxt(stream, V, fmt="%.17g %.17g %.17g")
        if len(F):
            np.savetxt(stream, F, fmt="3 %d %d %d")


def _write_ply(path, V, F, values, names, colors):
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(V)}",
              "property double x", "property double y", "property double z"]
    if values is not None:
        fields += [(item, "<f8") for item in names]
        header += [f"property double {item}" for item in names]
    channels = []
    if colors is not None:
        channels = ["red", "green", "blue", "alpha"][:colors.shape[1]]
        fields += [(channel, "u1") for channel in channels]
        header += [f"property uchar {channel}" for channel in channels]
    if len(F):
        header += [f"element face {len(F)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    vertex_rows = np.empty(len(V), dtype=fields)
    for axis, coordinate in enumerate("xyz"):
        vertex_rows[coordinate] = V[:, axis]
    if values is not None:
        for item, column in zip(names, values.T):
            vertex_rows[item] = column
    for channel, column in zip(channels, colors.T if colors is not None else ()):
        vertex_rows[channel] = column
    face_rows = np.empty(len(F), dtype=[("count", "u1"), ("indices", "<i4", (3,))])
    face_rows["count"] = 3
    face_rows["indices"] = F
    text = ("\n".join(header) + "\n").encode("ascii")  # before the file is opened
    with open(path, "wb") as stream:
        stream.write(text)
        stream.write(vertex_rows.tobytes())
        stream.write(face_rows.tobytes())


# --- reading PLY -----------------------------------------------------------------


class _Element:
    """One element of a PLY header: its name, count and properties."""

    def __init__(self, name, count):
        self.name, self.count = name, count
        self.properties = []  # (name, dtype) or (name, (count dtype, item dtype))

    @property
    def has_lists(self):
        return any(isinstance(kind, tuple) for _, kind in self.properties)


def _ply_type(path, number, token):
    if token not in _PLY_TYPES:
        raise ValueError(f"{path}: header line {number}: unknown PLY type {token!r}.")
    return _PLY_TYPES[token]


def _read_ply_header(path, data):
    """Parse the header of a PLY file; return the format, the elements and the body offset."""
    if not data.startswith(b"ply") or data[3:4] not in (b"\n", b"\r"):
        raise ValueError(f"{path}: not a PLY file (it does not start with a 'ply' line).")
    if data[3:4] == b"\r" and data[4:5] != b"\n":
        match = re.search(rb"\rend_header[ \t]*\r", data)  # old Mac line endings
    else:
        match = re.search(rb"\nend_header[ \t]*\r?\n", data)
    if match is None:
        raise ValueError(f"{path}: the PLY header has no 'end_header' line: the file is "
                         "truncated or not a PLY file.")
    lines = []
    for raw in data[:match.start()].splitlines():
        if raw.split(None, 1)[:1] in ([b"comment"], [b"obj_info"]):
            lines.append("comment")  # free text, in any encoding (trimesh writes UTF-8)
            continue
        try:
            lines.append(raw.decode("ascii"))
        except UnicodeDecodeError:
            raise ValueError(f"{path}: the PLY header is not ASCII text: the file is corrupt "
                             "or not a PLY file.") from None
    fmt, elements = None, []
    for number, line in enumerate(lines[1:], start=2):
        tokens = line.split()
        if not tokens or tokens[0] in ("comment", "obj_info"):
            continue
        if tokens[0] == "format" and len(tokens) == 3:
            fmt = tokens[1]
            if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise ValueError(f"{path}: unknown PLY format {fmt!r}.")
        elif tokens[0] == "element" and len(tokens) == 3:
            try:
                count = int(tokens[2])
            except ValueError:
                count = -1
            if count < 0:
                raise ValueError(f"{path}: header line {number}: bad element count "
                                 f"{tokens[2]!r}.")
            elements.append(_Element(tokens[1], count))
        elif tokens[0] == "property" and elements and len(tokens) in (3, 5):
            if len(tokens) == 3:
                kind = _ply_type(path, number, tokens[1])
            elif tokens[1] == "list":
                kind = (_ply_type(path, number, tokens[2]), _ply_type(path, number, tokens[3]))
            else:
                raise ValueError(f"{path}: header line {number} is not valid PLY: {line!r}.")
            if tokens[-1] in dict(elements[-1].properties):
                raise ValueError(f"{path}: header line {number}: the {elements[-1].name} "
                                 f"element has two properties named {tokens[-1]!r}.")
            elements[-1].properties.append((tokens[-1], kind))
        else:
            raise ValueError(f"{path}: header line {number} is not valid PLY: {line!r}.")
    if fmt is None:
        raise ValueError(f"{path}: the PLY header has no 'format' line.")
    return fmt, elements, match.end()


def _truncated(path, element, found):
    return ValueError(
        f"{path}: truncated PLY file: its header declares {element.count} {element.name} "
        f"elements, the file holds {found}."
    )


def _binary_element(path, element, data, offset, order):
    """Read one element of a binary PLY body; return its columns and the next offset."""
    if not element.has_lists:
        dtype = np.dtype([(name, order + kind) for name, kind in element.properties])
        available = (len(data) - offset) // dtype.itemsize if dtype.itemsize else 0
        if available < element.count:
            raise _truncated(path, element, available)
        rows = np.frombuffer(data, dtype=dtype, count=element.count, offset=offset)
        return {name: rows[name] for name in dtype.names}, offset + rows.nbytes
    # Fast path: every list of the element has 3 items (triangles).
    fields = []
    for index, (name, kind) in enumerate(element.properties):
        if isinstance(kind, tuple):
            fields += [(f"count{index}", order + kind[0]), (name, order + kind[1], (3,))]
        else:
            fields.append((name, order + kind))
    dtype = np.dtype(fields)
    if len(data) - offset >= dtype.itemsize * element.count:
        rows = np.frombuffer(data, dtype=dtype, count=element.count, offset=offset)
        counts = [rows[f"count{i}"] for i, (_, kind) in enumerate(element.properties)
                  if isinstance(kind, tuple)]
        if all(np.all(count == 3) for count in counts):
            columns = {name: rows[name] for name, _ in element.properties}
            return columns, offset + rows.nbytes
    # General case: one row at a time.
    columns = {name: [] for name, _ in element.properties}
    for row in range(element.count):
        for name, kind in element.properties:
            count_type, item_type = kind if isinstance(kind, tuple) else (None, kind)
            if count_type is not None:
                size = np.dtype(count_type).itemsize
                if offset + size > len(data):
                    raise _truncated(path, element, row)
                count = np.frombuffer(data, order + count_type, 1, offset)[0]
                offset += size
                if not (np.isfinite(count) and float(count).is_integer()):
                    raise ValueError(f"{path}: {element.name} {row} has a list length that "
                                     f"is not an integer ({float(count):g}): the file is "
                                     "malformed.")
                count = int(count)
                if count < 0:
                    raise ValueError(f"{path}: {element.name} {row} has a negative list "
                                     f"length ({count}): the file is malformed.")
            else:
                count = 1
            size = np.dtype(item_type).itemsize * count
            if offset + size > len(data):
                raise _truncated(path, element, row)
            items = np.frombuffer(data, order + item_type, count, offset)
            offset += size
            columns[name].append(items if count_type is not None else items[0])
    return columns, offset


def _ascii_element(path, element, lines, position):
    """Read one element of an ASCII PLY body; return its columns and the next position."""
    rows = lines[position:position + element.count]
    if len(rows) < element.count:
        raise _truncated(path, element, len(rows))
    where = f"{path}: the {element.name} elements"
    if not element.has_lists:
        n_properties = len(element.properties)
        tokens = " ".join(rows).split()
        if (len(tokens) != n_properties * element.count
                or any(len(row.split()) != n_properties for row in rows)):
            raise ValueError(f"{where} do not all have {n_properties} numbers: the file is "
                             "truncated or malformed.")
        try:
            table = np.array(tokens, dtype=np.float64).reshape(element.count, n_properties)
        except ValueError:
            raise ValueError(f"{where} hold text that is not a number.") from None
        columns = {name: table[:, j] for j, (name, _) in enumerate(element.properties)}
        return columns, position + element.count
    columns = {name: [] for name, _ in element.properties}
    for number, row in enumerate(rows):
        try:
            tokens = [float(token) for token in row.split()]
        except ValueError:
            raise ValueError(f"{where} hold text that is not a number (row {number}).") from None
        cursor = 0
        for name, kind in element.properties:
            if cursor >= len(tokens):
                raise ValueError(f"{where}: row {number} is cut short: the file is truncated "
                                 "or malformed.")
            if isinstance(kind, tuple):
                if not float(tokens[cursor]).is_integer():
                    raise ValueError(f"{where}: row {number} has a list length that is not "
                                     f"an integer ({tokens[cursor]!r}).")
                count = int(tokens[cursor])
                if count < 0:
                    raise ValueError(f"{where}: row {number} has a negative list length "
                                     f"({count}): the file is malformed.")
                items = tokens[cursor + 1:cursor + 1 + count]
                if len(items) != count:
                    raise ValueError(f"{where}: row {number} is cut short: the file is "
                                     "truncated or malformed.")
                columns[name].append(np.array(items))
                cursor += 1 + count
            else:
                columns[name].append(tokens[cursor])
                cursor += 1
        if cursor != len(tokens):
            raise ValueError(f"{where}: row {number} has more numbers than its properties.")
    return columns, position + element.count


def _vertex_indices(path, values):
    """``values`` as vertex indices (intp), or an error if they are not integers."""
    values = np.asarray(values)
    if values.dtype.kind != "i" and values.dtype.kind != "u":
        if not (np.all(np.isfinite(values)) and np.all(values == np.round(values))
                and np.all(np.abs(values) < 2.0**62)):
            raise ValueError(f"{path}: a face has a vertex index that is not an integer "
                             "of the range of int64.")
    return values.astype(np.intp)


def _face_triangles(path, columns, fan):
    """Triangles from a face element's columns (polygons split into fans)."""
    name = next((n for n in _FACE_LISTS if n in columns), None)
    if name is None:
        raise ValueError(f"{path}: the face element has no vertex_indices list.")
    lists = columns[name]
    if isinstance(lists, np.ndarray) and lists.ndim == 1:
        raise ValueError(f"{path}: the face element's {name} is a single number, not a "
                         "list property.")
    if isinstance(lists, np.ndarray):
        return _vertex_indices(path, lists)
    triangles = []
    for polygon in lists:
        polygon = [int(index) for index in _vertex_indices(path, polygon)]
        if len(polygon) < 3:
            raise ValueError(f"{path}: a face has fewer than 3 vertices.")
        triangles.extend(fan(polygon))
    return np.asarray(triangles, dtype=np.intp).reshape(-1, 3)


def read_ply(path, fan):
    """Vertices, triangles and the other vertex properties of a PLY file.

    Reads ASCII and binary (little and big endian) files, with any line
    endings in the header, any scalar vertex properties (list properties of
    the vertices are skipped) and faces as lists; other elements are skipped.
    A file cut
    short, or one whose header does not describe its body, raises a
    ``ValueError`` that says so.
    """
    data = Path(path).read_bytes()
    fmt, elements, offset = _read_ply_header(path, data)
    names = [element.name for element in elements]
    if "vertex" not in names:
        raise ValueError(f"{path}: the PLY header declares no vertex element.")
    found = {}
    if fmt == "ascii":
        lines = [line for line in data[offset:].decode("ascii", errors="replace").splitlines()
                 if line.strip()]
        position = 0
        for element in elements:
            columns, position = _ascii_element(path, element, lines, position)
            found.setdefault(element.name, columns)
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        for element in elements:
            columns, offset = _binary_element(path, element, data, offset, order)
            found.setdefault(element.name, columns)
    vertex = found["vertex"]
    element = elements[names.index("vertex")]
    kinds = dict(element.properties)
    if any(c not in kinds or isinstance(kinds[c], tuple) for c in "xyz"):
        raise ValueError(f"{path}: the vertex element must have scalar x, y and z "
                         f"properties; it has {[name for name, _ in element.properties]}.")
    vertices = np.column_stack([np.asarray(vertex[c], dtype=np.float64) for c in "xyz"])
    # Its other scalar properties are values on the vertices; lists (a vertex's texture
    # coordinates, say) are not.
    values = {name: np.asarray(column, dtype=np.float64) for name, column in vertex.items()
              if name not in ("x", "y", "z") and not isinstance(kinds[name], tuple)}
    if "face" not in found and any(name in found for name in ("tristrips", "tristrip")):
        raise ValueError(f"{path}: the mesh is stored as triangle strips, which this reader "
                         "does not take; save it with a face element (triangles or "
                         "polygons).")
    faces = (_face_triangles(path, found["face"], fan) if "face" in found
             else np.zeros((0, 3), dtype=np.intp))
    return vertices, faces, values

