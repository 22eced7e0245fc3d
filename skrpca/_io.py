"""Writing meshes with per-vertex values."""

import os
from pathlib import Path

import numpy as np

from ._validation import check_vertices_faces

__all__ = ["write_mesh"]


def _check_values(values, n_vertices):
    """``values`` as float64 scalars ``(n,)`` or colours ``(n, 3)``/``(n, 4)`` as uint8."""
    array = np.asarray(values)
    if array.dtype == object or not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(
            array):
        raise TypeError(f"values must hold real numbers, got dtype {array.dtype}.")
    if array.shape == (n_vertices,):
        array = array.astype(np.float64)
        if not np.all(np.isfinite(array)):
            raise ValueError("values has NaN or infinite entries.")
        return array, "scalar"
    if array.ndim == 2 and array.shape[0] == n_vertices and array.shape[1] in (3, 4):
        if np.issubdtype(array.dtype, np.floating):
            if not np.all(np.isfinite(array)) or array.min() < 0 or array.max() > 1:
                raise ValueError("float colours must lie in [0, 1].")
            array = np.round(array * 255)
        elif array.min() < 0 or array.max() > 255:
            raise ValueError("integer colours must lie in [0, 255].")
        return array.astype(np.uint8), "colour"
    raise ValueError(
        f"values must have shape ({n_vertices},) (a scalar per vertex) or "
        f"({n_vertices}, 3) / ({n_vertices}, 4) (a colour per vertex), got {array.shape}."
    )


def write_mesh(path, vertices, faces, values=None, *, name="value"):
    """Write a triangle mesh, optionally with a value or a colour per vertex.

    PLY files are binary (little endian), with ``double`` coordinates, so that
    :func:`read_mesh` gives back the same vertices; a scalar per vertex is a
    ``float`` vertex property called ``name`` (ParaView and MeshLab colour by
    it), colours are ``uchar`` ``red``, ``green``, ``blue`` (and ``alpha``)
    properties. OBJ files are text, with colours as the common ``v x y z r g
    b`` extension; they cannot hold scalars.

    Parameters
    ----------
    path : str or path-like
        A ``.ply`` or ``.obj`` file (overwritten).
    vertices : array-like of shape (n_vertices, 3)
        Vertex coordinates.
    faces : array-like of shape (n_faces, 3)
        Triangles (vertex indices).
    values : array-like of shape (n_vertices,) or (n_vertices, 3 or 4), default=None
        A scalar per vertex (an error, a function on the surface), or a
        colour per vertex: floats in ``[0, 1]`` or integers in ``[0, 255]``.
    name : str, default="value"
        The PLY property that holds scalar values.

    Returns
    -------
    path : pathlib.Path
        The file written.

    See Also
    --------
    read_mesh : Read OBJ, OFF and PLY meshes.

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
    """
    path = Path(os.fspath(path))
    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj"):
        raise ValueError(f"{path}: unsupported mesh format {suffix!r}; use .ply or .obj.")
    V, F = check_vertices_faces(vertices, faces)
    if V.shape[1] == 2:
        V = np.column_stack([V, np.zeros(len(V))])
    kind = None
    if values is not None:
        values, kind = _check_values(values, len(V))
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be a plain identifier, got {name!r}.")
    if suffix == ".obj":
        if kind == "scalar":
            raise ValueError("OBJ files cannot hold a scalar per vertex; write a .ply file, "
                             "or pass colours.")
        _write_obj(path, V, F, values)
    else:
        _write_ply(path, V, F, values, kind, name)
    return path


def _write_obj(path, V, F, colours):
    with open(path, "w") as stream:
        if colours is None:
            np.savetxt(stream, V, fmt="v %.17g %.17g %.17g")
        else:
            rows = np.column_stack([V, colours[:, :3] / 255.0])
            np.savetxt(stream, rows, fmt="v %.17g %.17g %.17g %.6g %.6g %.6g")
        np.savetxt(stream, F + 1, fmt="f %d %d %d")


def _write_ply(path, V, F, values, kind, name):
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(V)}",
              "property double x", "property double y", "property double z"]
    if kind == "scalar":
        fields.append((name, "<f4"))
        header.append(f"property float {name}")
    elif kind == "colour":
        channels = ["red", "green", "blue", "alpha"][:values.shape[1]]
        fields += [(channel, "u1") for channel in channels]
        header += [f"property uchar {channel}" for channel in channels]
    header += [f"element face {len(F)}", "property list uchar int vertex_indices",
               "end_header"]
    vertex_rows = np.empty(len(V), dtype=fields)
    for axis, coordinate in enumerate("xyz"):
        vertex_rows[coordinate] = V[:, axis]
    if kind == "scalar":
        vertex_rows[name] = values
    elif kind == "colour":
        for channel, column in zip(channels, values.T):
            vertex_rows[channel] = column
    face_rows = np.empty(len(F), dtype=[("count", "u1"), ("indices", "<i4", (3,))])
    face_rows["count"] = 3
    face_rows["indices"] = F
    with open(path, "wb") as stream:
        stream.write(("\n".join(header) + "\n").encode("ascii"))
        stream.write(vertex_rows.tobytes())
        stream.write(face_rows.tobytes())
