"""Drawing meshes with matplotlib (optional: the ``plot`` extra)."""

from numbers import Real

import numpy as np

__all__ = ["plot_mesh"]


def _require_matplotlib():
    """Import matplotlib, or raise an ImportError that says how to install it."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError("plotting needs matplotlib: pip install 'skrpca[plot]'.") from None
    return matplotlib


def _view_frame(view):
    """Orthonormal (right, up, toward the viewer) axes from a (right, up) pair."""
    try:
        right, up = (np.asarray(axis, dtype=np.float64) for axis in view)
    except (TypeError, ValueError):
        raise ValueError(f"view must be a pair of 3-vectors (right, up), got {view!r}.") from None
    if right.shape != (3,) or up.shape != (3,):
        raise ValueError("view must be a pair of 3-vectors (right, up).")
    if not (np.all(np.isfinite(right)) and np.all(np.isfinite(up)) and np.any(right)):
        raise ValueError(f"view must be a pair of finite 3-vectors (right, up), the right "
                         f"one not zero; got {right.tolist()}, {up.tolist()}.")
    right = right / np.linalg.norm(right)
    up = up - (up @ right) * right
    norm = np.linalg.norm(up)
    if norm == 0:
        raise ValueError("view: the up vector must not be parallel to the right vector.")
    up /= norm
    return right, up, np.cross(right, up)


def _front_faces(x, y, depth, corners):
    """Faces not hidden far behind the surface nearest the viewer.

    The page is cut into square cells about one edge long. A face is hidden when
    its centre lies more than two cells behind the nearest face centre of its own
    cell and of each of the eight cells around it (an empty neighbouring cell, as
    beside a silhouette, keeps it). Hidden faces would be painted over anyway;
    leaving them out about halves the drawing time of a closed surface.
    """
    from scipy.ndimage import minimum_filter

    edges = np.linalg.norm(corners[:, 1] - corners[:, 0], axis=1)
    cell = float(np.median(edges))
    if len(depth) < 1000 or not np.isfinite(cell) or cell <= 0:
        return np.ones(len(depth), dtype=bool)
    # At most 2048 cells a side (a stray vertex far away would otherwise ask for a
    # grid of its distance in edges squared); larger cells only keep more faces.
    cell = max(cell, max(float(np.ptp(x)), float(np.ptp(y))) / 2048)
    i = np.floor((x - x.min()) / cell).astype(np.int64)
    j = np.floor((y - y.min()) / cell).astype(np.int64)
    nearest = np.full((i.max() + 1, j.max() + 1), -np.inf)
    np.maximum.at(nearest, (i, j), depth)
    surface = minimum_filter(nearest, size=3, mode="constant", cval=-np.inf)
    return depth >= surface[i, j] - 2.0 * cell


def plot_mesh(
    vertices,
    faces,
    values=None,
    *,
    ax=None,
    view=((1, 0, 0), (0, 0, 1)),
    cmap="viridis",
    vmin=None,
    vmax=None,
    color=(0.75, 0.75, 0.72),
    shading=0.6,
):
    """Draw a triangle mesh in a 2-D axes, optionally coloured by vertex values.

    An orthographic view, drawn back to front (painter's order) with
    Lambertian shading from the viewer's direction; triangles hidden well
    behind the surface nearest the viewer are left out. Fast enough for
    meshes of tens of thousands of triangles, with no 3-D axes.

    Parameters
    ----------
    vertices : array-like of shape (n_vertices, 3)
        Vertex coordinates.
    faces : array-like of shape (n_faces, 3)
        Triangles.
    values : array-like of shape (n_vertices,), default=None
        A value per vertex (an error, say), mapped through ``cmap``; each
        triangle gets the mean of its corners. ``None`` paints ``color``.
    ax : matplotlib Axes, default=None
        Where to draw; the current axes if ``None``.
    view : pair of 3-vectors, default=((1, 0, 0), (0, 0, 1))
        The directions that point right and up on the page; the viewer looks
        along ``-(right x up)``.
    cmap : str or Colormap, default="viridis"
        Colour map for ``values``.
    vmin, vmax : float, default=None
        Range of ``values`` mapped onto the colour map (their extent if
        ``None``).
    color : colour, default=(0.75, 0.75, 0.72)
        Colour of the surface when ``values`` is ``None``.
    shading : float, default=0.6
        How much darker a triangle seen edge-on is than one facing the
        viewer, in ``[0, 1]``.

    Returns
    -------
    collection : matplotlib.collections.PolyCollection
        The drawn triangles; pass it to ``colorbar`` together with a
        ``ScalarMappable`` of the same ``cmap``, ``vmin`` and ``vmax``.

    Examples
    --------
    >>> from matplotlib.figure import Figure
    >>> from skrpca import plot_mesh
    >>> from skrpca.datasets import make_articulated
    >>> shape = make_articulated(n_poses=1, resolution=3, random_state=0)
    >>> ax = Figure().subplots()
    >>> collection = plot_mesh(shape.vertices[0], shape.faces, ax=ax, view=((1, 0, 0), (0, 0, 1)))
    >>> 0 < len(collection.get_paths()) <= len(shape.faces)  # hidden faces left out
    True
    """
    matplotlib = _require_matplotlib()
    from matplotlib import colors as mcolors
    from matplotlib.collections import PolyCollection

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n_vertices, 3), got {vertices.shape}.")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (n_faces, 3), got "
                         f"{faces.dtype} of shape {faces.shape}.")
    if not len(faces):
        raise ValueError("faces must hold at least one triangle.")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"faces index vertices outside [0, {len(vertices)}).")
    if not np.all(np.isfinite(vertices[faces])):
        raise ValueError("vertices of the faces must be finite (NaN or infinite found).")
    if (not isinstance(shading, Real) or isinstance(shading, bool)
            or not 0 <= shading <= 1):
        raise ValueError(f"shading must be a number in [0, 1], got {shading!r}.")
    right, up, toward = _view_frame(view)
    if isinstance(cmap, str):
        if cmap not in matplotlib.colormaps:
            raise ValueError(f"cmap must be a matplotlib colormap or its name, got {cmap!r}.")
        cmap = matplotlib.colormaps[cmap]
    elif not isinstance(cmap, mcolors.Colormap):
        raise TypeError(f"cmap must be a matplotlib colormap or its name, got {cmap!r}.")
    for name, limit in (("vmin", vmin), ("vmax", vmax)):
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, Real)
                                  or not np.isfinite(limit)):
            raise ValueError(f"{name} must be a finite number or None, got {limit!r}.")
    if vmin is not None and vmax is not None and not vmin <= vmax:
        raise ValueError(f"vmin must be at most vmax, got vmin={vmin!r} and vmax={vmax!r}.")
    if ax is None:
        import matplotlib.pyplot as plt

        ax = plt.gca()
    elif not hasattr(ax, "add_collection"):
        raise TypeError(f"ax must be a matplotlib Axes, got {type(ax).__name__}.")

    corners = vertices[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    lengths[lengths == 0] = 1.0
    facing = np.abs(normals @ toward) / lengths
    brightness = 1.0 - shading + shading * facing
    if values is None:
        rgb = np.tile(mcolors.to_rgb(color), (len(faces), 1))
    else:
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (len(vertices),):
            raise ValueError(
                f"values must have shape ({len(vertices)},), one per vertex, got {values.shape}."
            )
        finite = values[np.isfinite(values)]
        low = (finite.min() if finite.size else 0.0) if vmin is None else vmin
        high = (finite.max() if finite.size else 1.0) if vmax is None else vmax
        if not low <= high:  # one limit given, past the values' other end
            given, other = (("vmin", "largest") if vmax is None else ("vmax", "smallest"))
            raise ValueError(
                f"{given}={vmin if vmax is None else vmax!r} is past the {other} value, "
                f"{high if vmax is None else low:.6g}, which the other limit defaults "
                "to; give both vmin and vmax.")
        norm = mcolors.Normalize(vmin=low, vmax=high)
        means = values[faces].mean(axis=1)
        rgb = cmap(norm(means))[:, :3]
        # A triangle with a NaN corner has no value: it gets the surface colour.
        rgb[~np.isfinite(means)] = mcolors.to_rgb(color)
    shaded = rgb * brightness[:, None]

    centroids = corners.mean(axis=1)
    depth = centroids @ toward
    visible = _front_faces(centroids @ right, centroids @ up, depth, corners)
    order = np.flatnonzero(visible)[np.argsort(depth[visible])]  # farthest first
    projected = np.stack([corners @ right, corners @ up], axis=2)[order]
    collection = PolyCollection(
        projected, facecolors=shaded[order], edgecolors="none", antialiased=False
    )
    ax.add_collection(collection)
    low, high = projected.reshape(-1, 2).min(axis=0), projected.reshape(-1, 2).max(axis=0)
    pad = 0.02 * (high - low).max()
    ax.set_xlim(low[0] - pad, high[0] + pad)
    ax.set_ylim(low[1] - pad, high[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()
    return collection
