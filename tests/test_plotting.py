"""plot_mesh: painter's order, colours and input checks."""

import sys

import numpy as np
import pytest

from skrpca import _plotting, plot_mesh

matplotlib = pytest.importorskip("matplotlib")
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

# Two triangles facing the viewer (+z when right = x and up = y), one nearer.
VERTICES = np.array(
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0]], dtype=float
)
FACES = np.array([[3, 4, 5], [0, 1, 2]])  # the near one first


def draw(**kwargs):
    ax = Figure().subplots()
    return ax, plot_mesh(VERTICES, FACES, ax=ax, view=((1, 0, 0), (0, 1, 0)), **kwargs)


def test_far_triangles_are_drawn_first():
    _, collection = draw(values=np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0]), vmin=0, vmax=1)
    colors = collection.get_facecolors()
    colormap = matplotlib.colormaps["viridis"]
    # Both face the viewer (full brightness): the far one (value 0) first, the near last.
    np.testing.assert_allclose(colors[0, :3], colormap(0.0)[:3])
    np.testing.assert_allclose(colors[1, :3], colormap(1.0)[:3])


def test_a_triangle_with_a_nan_value_gets_the_surface_colour():
    values = np.array([0.0, 0.0, 0.0, np.nan, 1.0, 1.0])
    _, collection = draw(values=values, color="red")
    colors = collection.get_facecolors()
    np.testing.assert_allclose(colors[1, :3], [1.0, 0.0, 0.0])  # the near one, with the NaN
    # The other keeps the colour map, its range from the finite values.
    np.testing.assert_allclose(colors[0, :3], matplotlib.colormaps["viridis"](0.0)[:3])


def test_shading_darkens_triangles_seen_edge_on():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [1, 0, 0], [0, 0, 1.0]])
    ax = Figure().subplots()
    collection = plot_mesh(vertices, np.array([[0, 1, 2], [3, 4, 5]]), ax=ax,
                           view=((1, 0, 0), (0, 1, 0)), color="white", shading=0.6)
    brightness = sorted(collection.get_facecolors()[:, 0])
    np.testing.assert_allclose(brightness, [0.4, 1.0])


def test_axes_limits_cover_the_projection():
    ax, _ = draw()
    low, high = ax.get_xlim()
    assert low < 0 and high > 1
    assert ax.get_aspect() == 1.0


@pytest.mark.parametrize(
    "vertices, faces, kwargs, match",
    [
        (VERTICES[:, :2], FACES, {}, r"vertices must have shape \(n_vertices, 3\)"),
        (VERTICES, FACES[:, :2], {}, r"faces must be an integer array"),
        (VERTICES, FACES.astype(float), {}, r"faces must be an integer array .*got float64"),
        (VERTICES, FACES + 4, {}, r"outside \[0, 6\)"),
        (VERTICES, FACES, {"values": np.zeros(5)}, r"values must have shape \(6,\)"),
        (VERTICES, FACES, {"view": ((1, 0), (0, 1))}, "pair of 3-vectors"),
        (VERTICES, FACES, {"view": ((1, 0, 0), (2, 0, 0))}, "parallel"),
        (VERTICES, FACES, {"view": ((0, 0, 0), (0, 0, 1))}, "the right one not zero"),
        (VERTICES, FACES[:0], {}, "at least one triangle"),
        (np.where(np.arange(18).reshape(6, 3) == 4, np.nan, VERTICES), FACES, {},
         "must be finite"),
        (VERTICES, FACES, {"shading": 1.5}, r"shading must be a number in \[0, 1\]"),
        (VERTICES, FACES, {"view": 1}, "pair of 3-vectors"),
        (VERTICES, FACES, {"view": ((1, 0, 0), (0, 1, 0), (0, 0, 1))}, "pair of 3-vectors"),
        (VERTICES, FACES, {"cmap": "nope"}, "cmap must be a matplotlib colormap"),
        (VERTICES, FACES, {"values": np.arange(6.0), "vmin": 1, "vmax": 0},
         "vmin must be at most vmax"),
        (VERTICES, FACES, {"values": np.arange(6.0), "vmin": 9},
         "vmin=9 is past the largest value, 5, which the other limit defaults to"),
        (VERTICES, FACES, {"values": np.arange(6.0), "vmax": -1},
         "vmax=-1 is past the smallest value, 0, which the other limit defaults to"),
        (VERTICES, FACES, {"values": np.arange(6.0), "vmin": np.nan},
         "vmin must be a finite number or None, got nan"),
        (VERTICES, FACES, {"values": np.arange(6.0), "vmin": "a", "vmax": 1},
         "vmin must be a finite number or None"),
    ],
)
def test_plot_mesh_rejects(vertices, faces, kwargs, match):
    with pytest.raises(ValueError, match=match):
        plot_mesh(vertices, faces, ax=Figure().subplots(), **kwargs)


@pytest.mark.parametrize("kwargs, match", [({"cmap": None}, "cmap must be a matplotlib"),
                                           ({"ax": "x"}, "ax must be a matplotlib Axes")])
def test_plot_mesh_rejects_types(kwargs, match):
    kwargs = {"ax": Figure().subplots(), **kwargs}
    with pytest.raises(TypeError, match=match):
        plot_mesh(VERTICES, FACES, **kwargs)


def test_missing_matplotlib_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes the import fail
    with pytest.raises(ImportError, match=r"skrpca\[plot\]"):
        _plotting._require_matplotlib()


def test_hidden_faces_are_left_out_without_changing_the_picture(monkeypatch):
    from skrpca.datasets import make_articulated

    shape = make_articulated(n_poses=1, resolution=4, random_state=0)
    view = ((1, 0, 0), (0, 0, 1))

    def render():
        figure = Figure(figsize=(4, 3))
        FigureCanvasAgg(figure)
        collection = plot_mesh(shape.vertices[0], shape.faces, ax=figure.subplots(), view=view)
        figure.canvas.draw()
        return len(collection.get_paths()), np.asarray(figure.canvas.buffer_rgba()).copy()

    n_culled, culled = render()
    monkeypatch.setattr(_plotting, "_front_faces", lambda x, y, depth, corners:
                        np.ones(len(depth), dtype=bool))
    n_all, full = render()
    assert n_all == len(shape.faces) and n_culled < 0.8 * n_all
    assert np.mean(np.any(culled != full, axis=2)) < 1e-3


def test_a_stray_vertex_far_away_does_not_blow_up_the_culling_grid():
    # One triangle to a vertex 30,000 edges away: the grid of the hidden-face test
    # stays at most 2048 cells a side (it asked for tens of GiB).
    from skrpca.datasets import make_icosphere

    V, F = make_icosphere(3)
    V = np.vstack([V, [[3e4, 0.0, 3e4]]])
    F = np.vstack([F, [[0, 1, len(V) - 1]]])
    collection = plot_mesh(V, F, ax=Figure().subplots(), view=((1, 0, 0), (0, 0, 1)))
    assert 0 < len(collection.get_paths()) <= len(F)
