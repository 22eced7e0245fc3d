"""Tests of the cotangent Laplacian against hand-derived values, libigl and l(l+1)."""

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
from conftest import assert_valid_laplacian, bumpy, fuzz, icosphere, random_positions
from scipy.sparse.linalg import eigsh
from scipy.spatial import Delaunay

import skrpca
from skrpca import Laplacian, RegularizedPCA, cotangent_laplacian

DATA = Path(skrpca.__file__).parent / "datasets" / "data"

# Eigenvalues l (l + 1) of the unit sphere, l = 1..4, with multiplicity 2 l + 1.
SPHERE_EIGENVALUES = np.repeat([2.0, 6.0, 12.0, 20.0], [3, 5, 7, 9])


def sphere_spectrum_error(lap):
    """Mean relative error of the first 24 nonzero eigenvalues against l (l + 1)."""
    v0 = np.random.default_rng(0).uniform(-1, 1, lap.n_vertices)  # a fixed start
    values = eigsh(lap.stiffness, 25, M=sp.diags(lap.mass), sigma=-1e-8, which="LM",
                   v0=v0)[0]
    values = np.sort(values)[1:]
    return np.mean(np.abs(values - SPHERE_EIGENVALUES) / SPHERE_EIGENVALUES)


def triangle_area(V, F):
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def check_identities(lap, area, n_components=1):
    W = lap.stiffness
    assert abs(W - W.T).max() == 0
    np.testing.assert_allclose(W @ np.ones(lap.n_vertices), 0, atol=1e-12 * abs(W).max())
    np.testing.assert_allclose(lap.mass.sum(), area, rtol=1e-12)
    assert lap.n_connected_components == n_components


# --- hand-derived -------------------------------------------------------------


def test_acute_triangle_by_hand():
    # A=(0,0), B=(4,0), C=(1,2): cot A = 4/8, cot B = 12/8, cot C = 1/8, area 4.
    V = np.array([[0.0, 0, 0], [4, 0, 0], [1, 2, 0]])
    lap = cotangent_laplacian((V, np.array([[0, 1, 2]])))
    w_bc, w_ac, w_ab = 0.5 / 2, 1.5 / 2, 0.125 / 2
    expected = np.array(
        [
            [w_ab + w_ac, -w_ab, -w_ac],
            [-w_ab, w_ab + w_bc, -w_bc],
            [-w_ac, -w_bc, w_ac + w_bc],
        ]
    )
    np.testing.assert_allclose(lap.stiffness.toarray(), expected, rtol=1e-15)
    # Meyer et al.: (|AB|^2 cot C + |AC|^2 cot B) / 8 at A, and so on.
    np.testing.assert_allclose(lap.mass, [9.5 / 8, 8.5 / 8, 14 / 8], rtol=1e-15)
    barycentric = cotangent_laplacian((V, np.array([[0, 1, 2]])), mass="barycentric")
    np.testing.assert_allclose(barycentric.mass, [4 / 3] * 3, rtol=1e-15)


def test_obtuse_triangle_by_hand():
    # A=(0,0), B=(4,0), C=(1,0.5): cot A = 2, cot B = 6, cot C = -11/8 (obtuse), area 1.
    V = np.array([[0.0, 0, 0], [4, 0, 0], [1, 0.5, 0]])
    lap = cotangent_laplacian((V, np.array([[2, 0, 1]])))  # corner order does not matter
    W = lap.stiffness.toarray()
    np.testing.assert_allclose([W[1, 2], W[0, 2], W[0, 1]], [-1.0, -3.0, 11 / 16], rtol=1e-15)
    # Mixed area: half the triangle at the obtuse corner, a quarter at the others.
    np.testing.assert_allclose(lap.mass, [0.25, 0.25, 0.5], rtol=1e-15)


def test_regular_tetrahedron_by_hand():
    V = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])  # edge 2 sqrt(2)
    F = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    lap = cotangent_laplacian((V, F))
    # Every angle is 60 degrees: W[i, j] = -(2 cot 60) / 2 = -1 / sqrt(3).
    expected = (4 * np.eye(4) - np.ones((4, 4))) / np.sqrt(3)
    np.testing.assert_allclose(lap.stiffness.toarray(), expected, rtol=1e-14)
    face_area = np.sqrt(3) / 4 * 8
    np.testing.assert_allclose(lap.mass, np.full(4, face_area), rtol=1e-14)
    # W v = lambda A v: 0 and (4 / sqrt(3)) / face_area = 2 / 3 (three times).
    values = scipy.linalg.eigh(lap.stiffness.toarray(), np.diag(lap.mass), eigvals_only=True)
    np.testing.assert_allclose(values, [0, 2 / 3, 2 / 3, 2 / 3], atol=1e-14)


def test_non_manifold_edge_sums_its_three_triangles():
    # Three right isosceles triangles on the edge 0-1, each with a 90 degree
    # angle opposite it: cot 90 = 0, and 45 degree angles elsewhere.
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0.5, -0.5, 0]])
    F = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])
    lap = cotangent_laplacian((V, F))
    W = lap.stiffness.toarray()
    assert W[0, 1] == pytest.approx(0, abs=1e-15)
    np.testing.assert_allclose(W[0, 2:], -0.5, rtol=1e-14)
    np.testing.assert_allclose(W[0, 0], 1.5, rtol=1e-14)
    check_identities(lap, 3 * 0.25)


def planar_meshes():
    """A triangle, and a random planar Delaunay mesh with a T-junction."""
    rng = np.random.default_rng(5)
    xy = rng.uniform(0, 1, (60, 2))
    F = Delaunay(xy).simplices
    a, b, c = F[0]
    xy = np.vstack([xy, (xy[a] + xy[b]) / 2])
    F = np.vstack([F[1:], [[a, 60, c], [60, b, c], [a, b, 60]]])
    return [(np.array([[0.0, 0], [4, 0], [1, 2]]), np.array([[0, 1, 2]])), (xy, F)]


@pytest.mark.parametrize("mesh", planar_meshes())
@pytest.mark.parametrize("kwargs", [{}, {"mollify": 0}, {"intrinsic_delaunay": True}])
def test_planar_vertices_are_taken_at_z_zero(mesh, kwargs):
    V, F = mesh
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        flat = cotangent_laplacian((V, F), **kwargs)
        lifted = cotangent_laplacian((np.column_stack([V, np.zeros(len(V))]), F), **kwargs)
    np.testing.assert_array_equal(flat.stiffness.toarray(), lifted.stiffness.toarray())
    np.testing.assert_array_equal(flat.mass, lifted.mass)


# --- identities and libigl ----------------------------------------------------


def noisy_sphere():
    """An icosphere with jittered vertices: obtuse triangles everywhere."""
    V, F = icosphere(3)
    V = bumpy(V, 0.3) + 0.03 * np.random.default_rng(0).standard_normal(V.shape)
    return V, F


def horse():
    path = DATA / "tosca_horse.npz"
    if not path.exists():
        pytest.skip("the TOSCA horse data file is not installed")
    with np.load(path) as data:
        return data["vertices"][0].astype(np.float64), data["faces"].astype(np.int64)


@pytest.mark.parametrize("mesh_name", ["noisy_sphere", "small_mesh", "two_spheres", "horse"])
def test_agrees_with_libigl(mesh_name, request):
    igl = pytest.importorskip("igl")
    if mesh_name == "noisy_sphere":
        V, F = noisy_sphere()
    elif mesh_name == "horse":
        V, F = horse()
    else:
        V, F = request.getfixturevalue(mesh_name)
    V, F = np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    lap = cotangent_laplacian((V, F))
    reference = -igl.cotmatrix(V, F)
    assert abs(lap.stiffness - reference).max() <= 1e-12 * abs(reference).max()
    for mass, kind in [
        ("voronoi", igl.MASSMATRIX_TYPE_VORONOI),
        ("barycentric", igl.MASSMATRIX_TYPE_BARYCENTRIC),
    ]:
        expected = igl.massmatrix(V, F, kind).diagonal()
        got = cotangent_laplacian((V, F), mass=mass).mass
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15 * expected.max())


def test_identities_open_mesh(small_mesh):
    V, F = small_mesh
    lap = cotangent_laplacian((V, F))
    check_identities(lap, triangle_area(V, F).sum())
    values = scipy.linalg.eigvalsh(lap.stiffness.toarray())
    assert values[0] > -1e-12 * values[-1]


def test_two_components_have_two_constant_null_vectors(two_spheres):
    V, F = two_spheres
    lap = cotangent_laplacian((V, F), mass="barycentric")
    check_identities(lap, triangle_area(V, F).sum(), n_components=2)
    values, vectors = scipy.linalg.eigh(lap.stiffness.toarray(), np.diag(lap.mass))
    np.testing.assert_allclose(values[:2], 0, atol=1e-10)
    assert values[2] > 1e-2
    # The null space is spanned by the indicator functions of the components.
    labels = lap.component_labels
    for vector in vectors[:, :2].T:
        for c in range(2):
            part = vector[labels == c]
            np.testing.assert_allclose(part, part[0], atol=1e-9)


def test_icosphere_spectrum_converges():
    errors = []
    for level in (3, 4, 5):  # 642, 2562 and 10242 vertices
        lap = cotangent_laplacian(icosphere(level))
        np.testing.assert_allclose(lap.mass.sum(), 4 * np.pi, rtol=5e-3)
        errors.append(sphere_spectrum_error(lap))
    assert lap.n_vertices == 10242
    assert errors[2] < 2e-3
    assert errors[0] > errors[1] > errors[2]


# --- real geometry ------------------------------------------------------------


def with_sliver_and_needle():
    V, F = icosphere(1)
    n = len(V)
    # A collinear (zero-area) triangle: a new vertex at the midpoint of edge 0-1,
    # glued to that edge; and a needle whose apex is almost on the edge 0-1.
    midpoint = (V[F[0, 0]] + V[F[0, 1]]) / 2
    needle = midpoint + 1e-12 * V[F[0, 2]]
    V = np.vstack([V, midpoint, needle])
    F = np.vstack([F, [[F[0, 0], F[0, 1], n], [F[0, 1], F[0, 0], n + 1], [n, n + 1, F[0, 2]]]])
    return V, F


def test_degenerate_triangles_without_mollification_give_finite_psd_weights():
    V, F = with_sliver_and_needle()
    lap = cotangent_laplacian((V, F), mollify=0)
    W = lap.stiffness.toarray()
    assert np.all(np.isfinite(W)) and np.all(np.isfinite(lap.mass))
    # Each cotangent is clamped to 1e8, so each weight is at most 3 x 1e8 / 2.
    assert np.abs(W).max() < 2e8
    values = scipy.linalg.eigvalsh(W)
    assert values[0] > -1e-12 * values[-1]
    check_identities(lap, triangle_area(V, F).sum())


def mollified_lengths(V, F, mollify):
    """Edge lengths plus the mollification epsilon, from its definition."""
    lengths = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F[:, [2, 0, 1]]], axis=2)
    margin = lengths.sum(axis=1) - 2 * lengths.max(axis=1)
    return lengths + max(0.0, mollify * lengths.mean() - margin.min())


def heron(lengths):
    a, b, c = lengths.T
    s = (a + b + c) / 2
    return np.sqrt(s * (s - a) * (s - b) * (s - c))


def test_mollified_collinear_triangle_by_hand():
    # Corners (0, 0), (2, 0), (1, 0): opposite edges 1, 1, 2; margin 0, so every
    # length grows by epsilon = 1e-3 x the mean length, 4 / 3.
    V = np.array([[0.0, 0, 0], [2, 0, 0], [1, 0, 0]])
    with pytest.warns(UserWarning, match=r"1 triangles are degenerate .* lengthened by 0.00133 "
                      r".* pass mollify=0 to keep their lengths"):
        lap = cotangent_laplacian((V, np.array([[0, 1, 2]])), mollify=1e-3)
    lengths = np.array([1.0, 1.0, 2.0]) + 1e-3 * 4 / 3
    # Angles by the law of cosines, cotangents through arccos and tan.
    cot = []
    for c in range(3):
        a, b, opposite = lengths[(c + 1) % 3], lengths[(c + 2) % 3], lengths[c]
        cot.append(1 / np.tan(np.arccos((a * a + b * b - opposite * opposite) / (2 * a * b))))
    W = lap.stiffness.toarray()
    # W[i, j] = -cot(corner opposite edge ij) / 2; edge 1-2 is opposite corner 0.
    np.testing.assert_allclose([W[1, 2], W[0, 2], W[0, 1]], -np.array(cot) / 2, rtol=1e-9)
    # Obtuse at corner 2: half the area there, a quarter at the others.
    area = heron(lengths[None])[0]
    np.testing.assert_allclose(lap.mass, [area / 4, area / 4, area / 2], rtol=1e-9)
    assert scipy.linalg.eigvalsh(W)[0] > -1e-12 * np.abs(W).max()


def test_mollified_thin_triangle_by_hand():
    # Corners (0, 0), (2, 0), (1, 0.01): a margin of 1e-4 in the triangle inequality,
    # below 1e-3 x the mean length, so every length grows by that less the margin.
    V = np.array([[0.0, 0, 0], [2, 0, 0], [1, 0.01, 0]])
    lengths = np.array([np.hypot(1, 0.01), np.hypot(1, 0.01), 2.0])  # opposite 0, 1, 2
    margin = lengths.sum() - 2 * lengths.max()
    assert 0 < margin < 1e-3 * lengths.mean()
    lengths = lengths + 1e-3 * lengths.mean() - margin
    with pytest.warns(UserWarning, match="1 triangles are degenerate"):
        W = cotangent_laplacian((V, np.array([[0, 1, 2]])), mollify=1e-3).stiffness.toarray()
    cot = []
    for c in range(3):
        a, b, opposite = lengths[(c + 1) % 3], lengths[(c + 2) % 3], lengths[c]
        cot.append(1 / np.tan(np.arccos((a * a + b * b - opposite * opposite) / (2 * a * b))))
    np.testing.assert_allclose([W[1, 2], W[0, 2], W[0, 1]], -np.array(cot) / 2, rtol=1e-9)


def test_mollification_changes_nothing_on_clean_meshes(small_mesh):
    for V, F in (noisy_sphere(), small_mesh, icosphere(3)):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            lap = cotangent_laplacian((V, F))
        plain = cotangent_laplacian((V, F), mollify=0)
        assert abs(lap.stiffness - plain.stiffness).max() == 0
        np.testing.assert_array_equal(lap.mass, plain.mass)


def t_junction(level, split):
    """An icosphere with a vertex at the midpoint of the edge a-b of face 0 and
    a zero-area face (a, b, m); with ``split`` face 0 is split at m as well."""
    V, F = icosphere(level)
    n = len(V)
    a, b, c = F[0]
    V = np.vstack([V, (V[a] + V[b]) / 2])
    faces = [F[1:], [[a, n, c], [n, b, c]]] if split else [F]
    return V, np.vstack(faces + [[[a, b, n]]])


@pytest.mark.parametrize("split", [False, True])
def test_t_junction_gives_a_psd_operator_and_a_finite_fit(split):
    V, F = t_junction(3, split)
    with pytest.warns(UserWarning, match="1 triangles are degenerate"):
        lap = cotangent_laplacian((V, F))
    W = lap.stiffness.toarray()
    assert np.all(np.isfinite(W)) and np.all(lap.mass > 0)
    values = scipy.linalg.eigvalsh(W)
    assert values[0] > -1e-12 * values[-1] and values[1] > 1e-9 * values[-1]
    # The weights stay moderate: about 1 / sqrt(mollify), not the 1e8 of a clamp.
    assert np.abs(W).max() < 1e3
    np.testing.assert_allclose(
        lap.mass.sum(), heron(mollified_lengths(V, F, 1e-5)).sum(), rtol=1e-12
    )
    # The low spectrum is the sphere's, as on the clean icosphere.
    clean = sphere_spectrum_error(cotangent_laplacian(icosphere(3)))
    assert abs(sphere_spectrum_error(lap) - clean) < 1e-3
    X = np.random.default_rng(0).normal(size=(12, len(V))) + np.sin(3 * V[:, 0])
    model = RegularizedPCA(n_components=4, mu=0.1, laplacian=lap).fit(X)
    assert np.all(np.isfinite(model.components_))


def meshes_as_they_come():
    """Small meshes with each kind of defect the builder accepts."""
    V, F = icosphere(2)
    n = len(V)
    two = (np.vstack([V, V + 3.0]), np.vstack([F, F + n]))
    # Vertex 0 copied: the faces around it use the copy (a cut), one face kept.
    cut = (np.vstack([V, V[:1]]), np.where((F == 0) & (np.arange(len(F)) % 2 == 0)[:, None], n, F))
    fin = (np.vstack([V, [[0.0, 0.0, 2.0]]]), np.vstack([F, [[F[0, 0], F[0, 1], n]]]))
    bowtie = (np.vstack([V, [[0.0, 2.0, 2.0], [0.0, 2.0, 3.0]]]), np.vstack([F, [[0, n, n + 1]]]))
    return {
        "sliver and needle": with_sliver_and_needle(),
        "T-junction": t_junction(2, False),
        "split T-junction": t_junction(2, True),
        "duplicate vertex": cut,
        "non-manifold edge": fin,
        "non-manifold vertex": bowtie,
        "two components": two,
        "unreferenced vertex": (np.vstack([V, [[5.0, 0, 0]]]), F),
        "repeated index": (V, np.vstack([F, [[1, 1, 2]]])),
    }


@pytest.mark.parametrize("name", list(meshes_as_they_come()))
@pytest.mark.parametrize("intrinsic_delaunay", [False, True])
def test_meshes_as_they_come_give_operators_that_fit(name, intrinsic_delaunay):
    V, F = meshes_as_they_come()[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        lap = cotangent_laplacian((V, F), intrinsic_delaunay=intrinsic_delaunay)
    assert_valid_laplacian(lap)
    rng = np.random.default_rng(3)
    X = np.sin(V @ rng.normal(size=(3, 10))).T + 0.1 * rng.normal(size=(10, len(V)))
    model = RegularizedPCA(n_components=4, mu=0.5, laplacian=lap).fit(X)
    assert np.all(np.isfinite(model.components_))
    assert np.all(np.isfinite(model.transform(X)))


def test_non_manifold_vertex_gives_a_psd_operator():
    # Two triangles that share only vertex 0 (a bowtie), and a third glued to one of them.
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.5], [1, 1, 0]])
    F = np.array([[0, 1, 2], [0, 3, 4], [1, 5, 2]])
    lap = cotangent_laplacian((V, F))
    check_identities(lap, triangle_area(V, F).sum())
    assert scipy.linalg.eigvalsh(lap.stiffness.toarray())[1] > 0


def test_unreferenced_vertex_is_its_own_component():
    V, F = icosphere(1)
    with pytest.warns(
        UserWarning, match=r"1 of the 43 vertices are used by no face \(first: vertex 42\)"
    ):
        lap = cotangent_laplacian((np.vstack([V, [[2.0, 0, 0]]]), F))
    reference = cotangent_laplacian((V, F))
    np.testing.assert_allclose(lap.mass[42], 1e-8 * reference.mass.mean(), rtol=1e-12)
    np.testing.assert_array_equal(lap.mass[:42], reference.mass)
    assert lap.stiffness[42].nnz == 0 and lap.n_connected_components == 2
    X = np.random.default_rng(1).normal(size=(8, 43))
    model = RegularizedPCA(n_components=3, mu=1.0, laplacian=lap).fit(X)
    assert np.all(np.isfinite(model.components_))


def test_vertex_only_in_zero_area_triangles():
    # Vertex 3 is the midpoint of edge 0-1 and only in the collinear triangle 0-1-3.
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [1, 0, 0]])
    F = np.array([[0, 1, 2], [0, 1, 3]])
    with pytest.raises(
        ValueError, match=r"1 vertices have zero area \(first: vertex 3\).*Use mollify > 0"
    ):
        cotangent_laplacian((V, F), mollify=0)
    with pytest.warns(UserWarning, match="1 triangles are degenerate"):
        lap = cotangent_laplacian((V, F))
    assert lap.mass[3] > 0
    np.testing.assert_allclose(lap.mass.sum(), heron(mollified_lengths(V, F, 1e-5)).sum(),
                               rtol=1e-12)


def test_faces_with_a_repeated_vertex_are_left_out():
    V, F = icosphere(1)
    with pytest.warns(UserWarning, match=r"2 faces repeat a vertex index \(first: face 80\)"):
        lap = cotangent_laplacian((V, np.vstack([F, [[0, 0, 1], [5, 6, 5]]])))
    reference = cotangent_laplacian((V, F))
    assert abs(lap.stiffness - reference.stiffness).max() == 0
    # Messages name faces by the caller's index: the sliver is face 81, not 80.
    sliver = np.vstack([V, (V[F[0, 0]] + V[F[0, 1]]) / 2])
    with pytest.warns(UserWarning, match=r"1 triangles are degenerate .*\(first: face 81\)"), \
            pytest.warns(UserWarning, match=r"1 faces repeat a vertex index \(first: face 0\)"):
        cotangent_laplacian((sliver, np.vstack([[[0, 0, 1]], F, [[F[0, 0], F[0, 1], 42]]])))
    with pytest.raises(ValueError, match="every face repeats a vertex index"):
        cotangent_laplacian((V, np.array([[0, 0, 1]])))
    with pytest.raises(ValueError, match="every face are at one position"), pytest.warns(
        UserWarning, match="2 vertices share their position with an earlier"
    ):
        cotangent_laplacian((np.zeros((3, 3)), np.array([[0, 1, 2]])))


@pytest.mark.parametrize(
    "mollify, error, match",
    [
        ("1e-5", TypeError, "mollify must be a real number, got str"),
        (True, TypeError, "mollify must be a real number, got bool"),
        (-1e-5, ValueError, r"mollify must be in \[0, 1\], got -1e-05"),
        (np.nan, ValueError, r"mollify must be in \[0, 1\], got nan"),
    ],
)
def test_invalid_mollify_raises(mollify, error, match):
    with pytest.raises(error, match=match):
        cotangent_laplacian((np.eye(3), np.array([[0, 1, 2]])), mollify=mollify)


def test_coincident_vertices_warn_and_cut_the_surface():
    # Two triangles sharing the edge 0-1 geometrically but not by index.
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [1, 0, 0], [1, -1, 0]])
    F = np.array([[0, 1, 2], [3, 5, 4]])
    with pytest.warns(UserWarning, match=r"2 vertices share their position .* vertices 0 and 3"):
        lap = cotangent_laplacian((V, F))
    assert lap.n_connected_components == 2


def test_face_orientation_does_not_matter(small_mesh):
    V, F = small_mesh
    flipped = F.copy()
    flipped[::2] = flipped[::2, ::-1]
    a, b = cotangent_laplacian((V, F)), cotangent_laplacian((V, flipped))
    assert abs(a.stiffness - b.stiffness).max() <= 1e-15 * abs(a.stiffness).max()
    np.testing.assert_allclose(a.mass, b.mass, rtol=1e-14)


# --- inputs -------------------------------------------------------------------


def assert_same_laplacian(a, b):
    assert isinstance(a, Laplacian) and isinstance(b, Laplacian)
    assert abs(a.stiffness - b.stiffness).max() == 0
    np.testing.assert_array_equal(a.mass, b.mass)


def test_open3d_meshes_give_the_same_matrices(small_mesh):
    o3d = pytest.importorskip("open3d")
    V, F = small_mesh
    legacy = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32))
    )
    tensor = o3d.t.geometry.TriangleMesh.from_legacy(legacy, vertex_dtype=o3d.core.float64)
    reference = cotangent_laplacian((V, F))
    assert_same_laplacian(cotangent_laplacian(legacy), reference)
    assert_same_laplacian(cotangent_laplacian(tensor), reference)


def test_trimesh_and_meshio_meshes_give_the_same_matrices(small_mesh):
    trimesh = pytest.importorskip("trimesh")
    meshio = pytest.importorskip("meshio")
    V, F = small_mesh
    reference = cotangent_laplacian((V, F))
    assert_same_laplacian(cotangent_laplacian(trimesh.Trimesh(V, F, process=False)), reference)
    half = len(F) // 2  # two triangle blocks and a vertex block, as files often have
    mesh = meshio.Mesh(V, [("triangle", F[:half]), ("vertex", np.arange(3)[:, None]),
                           ("triangle", F[half:])])
    assert_same_laplacian(cotangent_laplacian(mesh), reference)
    with pytest.raises(ValueError, match="no triangle cells"):
        cotangent_laplacian(meshio.Mesh(V, [("vertex", np.arange(3)[:, None])]))


class PolyData:
    """pyvista.PolyData's layout: ``points`` and the padded ``faces`` array."""

    __module__ = "pyvista.core.pointset"

    def __init__(self, points, faces):
        self.points, self.faces = points, faces


def test_pyvista_style_meshes_are_read_by_their_attributes(small_mesh):
    V, F = small_mesh
    padded = np.column_stack([np.full(len(F), 3), F]).ravel()
    assert_same_laplacian(cotangent_laplacian(PolyData(V, padded)),
                          cotangent_laplacian((V, F)))
    quads = np.array([4, 0, 1, 2, 3])
    with pytest.raises(ValueError, match="call mesh.triangulate"):
        cotangent_laplacian(PolyData(V, quads))


def test_mesh_files_give_the_same_matrices(small_mesh, tmp_path):
    V, F = small_mesh
    obj = tmp_path / "mesh.obj"
    obj.write_text(
        "".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    )
    off = tmp_path / "mesh.off"
    off.write_text(
        f"OFF\n{len(V)} {len(F)} 0\n"
        + "".join(f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in F)
    )
    reference = cotangent_laplacian((V, F))
    assert_same_laplacian(cotangent_laplacian(obj), reference)
    assert_same_laplacian(cotangent_laplacian(str(off)), reference)


def test_ply_files_written_by_open3d_are_read(small_mesh, tmp_path):
    o3d = pytest.importorskip("open3d")
    V, F = small_mesh
    path = tmp_path / "mesh.ply"
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32))
    )
    assert o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=True)
    # The file keeps the vertex order and faces; its coordinates are rounded.
    stored = o3d.io.read_triangle_mesh(str(path))
    V_stored = np.asarray(stored.vertices)
    np.testing.assert_array_equal(np.asarray(stored.triangles), F)
    np.testing.assert_allclose(V_stored, V, atol=1e-5)
    assert_same_laplacian(cotangent_laplacian(path), cotangent_laplacian((V_stored, F)))


def test_missing_mesh_file_raises(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such mesh file"):
        cotangent_laplacian(tmp_path / "missing.obj")


def test_ply_is_read_without_open3d(tmp_path, monkeypatch):
    V, F = icosphere(1)
    path = skrpca.write_mesh(tmp_path / "mesh.ply", V, F)
    monkeypatch.setitem(sys.modules, "open3d", None)  # makes "import open3d" fail
    assert_same_laplacian(cotangent_laplacian(path), cotangent_laplacian((V, F)))


def test_point_cloud_file_points_to_knn_laplacian(tmp_path):
    path = skrpca.write_mesh(tmp_path / "points.ply", icosphere(1)[0])
    with pytest.raises(ValueError, match="knn_laplacian"):
        cotangent_laplacian(path)


def test_open3d_is_not_imported_for_arrays():
    # Covers knn_laplacian too: neither builder imports open3d for plain arrays.
    code = (
        "import sys, numpy as np, skrpca\n"
        "skrpca.cotangent_laplacian((np.eye(3), np.array([[0, 1, 2]])))\n"
        "skrpca.knn_laplacian(np.random.default_rng(0).normal(size=(50, 3)))\n"
        "print('open3d' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_invalid_mass_raises():
    mesh = (np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(
        ValueError, match=r"mass must be one of \('voronoi', 'barycentric'\), got 'full'"
    ):
        cotangent_laplacian(mesh, mass="full")
    with pytest.raises(ValueError, match="mass must be one of"):
        cotangent_laplacian(mesh, mass=None)


@pytest.mark.parametrize("mesh", [np.eye(3), (np.eye(3),), 3.0, {"V": np.eye(3)}])
def test_unsupported_mesh_type_raises(mesh):
    with pytest.raises(TypeError, match=r"mesh must be a \(V, F\) pair of arrays"):
        cotangent_laplacian(mesh)


def test_out_of_range_face_index_raises_before_assembly():
    with pytest.raises(ValueError, match=r"F has vertex index 3 outside \[0, 3\)"):
        cotangent_laplacian((np.eye(3), np.array([[0, 1, 3]])))


# --- intrinsic Delaunay --------------------------------------------------------


def jittered_sphere(level, amplitude, seed=0):
    """An icosphere whose vertices are moved along the unit sphere by ``amplitude``
    times the mean spacing: many edges are no longer Delaunay."""
    V, F = icosphere(level)
    spacing = np.sqrt(4 * np.pi / len(V))
    V = V + amplitude * spacing * np.random.default_rng(seed).normal(size=V.shape)
    return V / np.linalg.norm(V, axis=1, keepdims=True), F


@pytest.mark.parametrize("scale", [1e-160, 1e160])
def test_a_mesh_whose_areas_leave_double_precision_asks_to_be_rescaled(scale):
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="Rescale it first"):
        cotangent_laplacian((V * scale, F))
    # Inside it, the weights do not depend on the units and the masses follow them.
    plain = cotangent_laplacian((V, F))
    for unit in (1e-100, 1e100):
        scaled = cotangent_laplacian((V * unit, F))
        np.testing.assert_allclose(scaled.stiffness.toarray(), plain.stiffness.toarray(),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(scaled.mass, plain.mass * unit**2, rtol=1e-12)
    # By a power of two, the same bits.
    halved = cotangent_laplacian((V / 2, F))
    assert abs(halved.stiffness - plain.stiffness).max() == 0
    np.testing.assert_array_equal(halved.mass, plain.mass / 4)


def test_intrinsic_delaunay_flips_a_non_delaunay_diagonal_by_hand():
    # A flat rhombus i=(0,0), j=(2,0), k=(1,0.2), l=(1,-0.2) split along i-j: the
    # angles at k and l are obtuse, so i-j is flipped to k-l and no entry i-j is left.
    V = np.array([[0.0, 0, 0], [2, 0, 0], [1, 0.2, 0], [1, -0.2, 0]])
    lap = cotangent_laplacian((V, np.array([[0, 1, 2], [1, 0, 3]])), intrinsic_delaunay=True)
    W = lap.stiffness.toarray()
    assert W[0, 1] == 0
    # Edge k-l: the angle at i (and at j) is 2 atan(0.2 / 1), on both sides.
    np.testing.assert_allclose(W[2, 3], -1 / np.tan(2 * np.arctan(0.2)), rtol=1e-12)
    # Edge i-k: opposite the corner l of triangle (k, i, l), between l-k and l-i.
    a, b = V[2] - V[3], V[0] - V[3]
    angle = np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    np.testing.assert_allclose(W[0, 2], -0.5 / np.tan(angle), rtol=1e-12)
    # The masses are the Voronoi areas of the flipped triangles (k, i, l) and (l, j, k),
    # acute, of area 0.2: cot 0.2 at k and l, 1 / tan(2 atan 0.2) = 2.4 at i and j,
    # |ik|^2 = 1.04 and |kl|^2 = 0.16. At i, (1.04 x 0.2 + 1.04 x 0.2) / 8 = 0.052; at k,
    # twice (1.04 x 0.2 + 0.16 x 2.4) / 8 = 0.148.
    np.testing.assert_allclose(lap.mass, [0.052, 0.052, 0.148, 0.148], rtol=1e-12)


@pytest.mark.parametrize("mesh_name", ["noisy_sphere", "jittered_sphere", "small_mesh"])
def test_intrinsic_delaunay_agrees_with_libigl(mesh_name, request):
    igl = pytest.importorskip("igl")
    if mesh_name == "noisy_sphere":
        V, F = noisy_sphere()
    elif mesh_name == "jittered_sphere":
        V, F = jittered_sphere(3, 0.4)
    else:
        V, F = request.getfixturevalue(mesh_name)
    V, F = np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    lap = cotangent_laplacian((V, F), intrinsic_delaunay=True)
    reference = -igl.intrinsic_delaunay_cotmatrix(V, F)[0]
    assert abs(lap.stiffness - reference).max() <= 1e-12 * abs(reference).max()
    W = lap.stiffness - sp.diags(lap.stiffness.diagonal())
    if mesh_name != "small_mesh":  # closed: every edge is interior, so every weight >= 0
        assert W.max() <= 1e-12 * abs(W).max()
    np.testing.assert_allclose(lap.mass.sum(), triangle_area(V, F).sum(), rtol=1e-12)
    # Vertex by vertex: libigl's Voronoi masses of its intrinsic triangulation.
    _, lengths, faces = igl.intrinsic_delaunay_cotmatrix(V, F)
    masses = igl.massmatrix_intrinsic(lengths, faces, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    np.testing.assert_allclose(lap.mass, masses, rtol=1e-10)


def test_intrinsic_delaunay_changes_nothing_on_a_delaunay_mesh():
    V, F = icosphere(3)
    a = cotangent_laplacian((V, F), intrinsic_delaunay=True)
    b = cotangent_laplacian((V, F))
    assert abs(a.stiffness - b.stiffness).max() == 0
    np.testing.assert_array_equal(a.mass, b.mass)


def test_intrinsic_delaunay_accuracy_on_a_jittered_sphere():
    # Not more accurate than the plain operator on these meshes (see the guide),
    # but within a fraction of a percent of it.
    V, F = jittered_sphere(4, 0.2)
    plain = sphere_spectrum_error(cotangent_laplacian((V, F)))
    flipped = sphere_spectrum_error(cotangent_laplacian((V, F), intrinsic_delaunay=True))
    assert plain < 0.005 and flipped < 0.005


def test_intrinsic_delaunay_flips_are_bounded(monkeypatch):
    # Every round flips at least one edge and the flips terminate; the bound on
    # the rounds only guards against a loop. The rhombus needs one round.
    import skrpca._cotangent as cotangent

    monkeypatch.setattr(cotangent, "_MAX_FLIP_ROUNDS", 1)
    V = np.array([[0.0, 0, 0], [2, 0, 0], [1, 0.2, 0], [1, -0.2, 0]])
    with pytest.raises(RuntimeError, match="flips did not finish in 1 rounds"):
        cotangent_laplacian((V, np.array([[0, 1, 2], [1, 0, 3]])), intrinsic_delaunay=True)


def test_intrinsic_delaunay_does_not_flip_rounding_on_needle_triangles(monkeypatch):
    # A sphere stretched to semi-axes 1, 1e-3 and 1e3: its cotangents are
    # differences of terms a million times larger, whose rounding once flipped one
    # edge back and forth until the bound on the rounds (100,000). The flips now
    # finish in a few rounds.
    import skrpca._cotangent as cotangent

    monkeypatch.setattr(cotangent, "_MAX_FLIP_ROUNDS", 100)
    V, F = icosphere(2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the needles are mollified, with a warning
        lap = cotangent_laplacian((V * [1.0, 1e-3, 1e3], F), intrinsic_delaunay=True)
    assert_valid_laplacian(lap)


def test_intrinsic_delaunay_must_be_a_bool():
    with pytest.raises(TypeError, match="intrinsic_delaunay must be True or False, got str"):
        cotangent_laplacian((np.eye(3), np.array([[0, 1, 2]])), intrinsic_delaunay="yes")


# --- properties on random small meshes, degenerate ones included ----------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402

PROPERTY_SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


@st.composite
def small_meshes(draw):
    """Vertices on a coarse lattice (so coincident vertices, collinear and
    zero-area triangles, T-junctions and non-manifold edges are common), or
    generic ones; faces drawn at random, repeated vertices included."""
    n_vertices = draw(st.integers(3, 9))
    if draw(st.booleans()):
        V = draw(arrays(np.int64, (n_vertices, 3), elements=st.integers(-2, 2))).astype(float)
    else:
        V = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).normal(size=(n_vertices, 3))
    F = draw(arrays(np.int64, (draw(st.integers(1, 12)), 3),
                    elements=st.integers(0, n_vertices - 1)))
    return V, F


def build_quietly(V, F, **kwargs):
    """The operator, or None where the mesh is rejected with a ValueError."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            return cotangent_laplacian((V, F), **kwargs)
        except ValueError as exc:
            assert "no triangle" in str(exc) or "no area" in str(exc)
            return None


def rigid_motion(seed):
    rng = np.random.default_rng(seed)
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return rotation, rng.uniform(-10, 10, 3)


@PROPERTY_SETTINGS
@given(small_meshes(), st.booleans())
def test_random_meshes_give_psd_operators_with_positive_mass(mesh, intrinsic_delaunay):
    lap = build_quietly(*mesh, intrinsic_delaunay=intrinsic_delaunay)
    if lap is None:  # only meshes with no triangle or no area are rejected
        V, F = mesh
        F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0])]
        assert F.size == 0 or np.all(V[F] == V[F][:, :1])
        return
    assert_valid_laplacian(lap)
    # The null space is the locally constant functions, one per component:
    # without one vertex per component the stiffness is positive definite.
    W = lap.stiffness.toarray()
    labels = lap.component_labels
    keep = np.ones(len(W), dtype=bool)
    keep[np.unique(labels, return_index=True)[1]] = False
    for c in range(lap.n_connected_components):
        np.testing.assert_allclose(W @ (labels == c), 0, atol=1e-12 * np.abs(W).max())
    if keep.any():
        np.linalg.cholesky(W[np.ix_(keep, keep)])


@PROPERTY_SETTINGS
@given(small_meshes(), st.booleans(), st.randoms(use_true_random=False))
def test_relabelling_vertices_and_faces_permutes_the_operator(mesh, intrinsic_delaunay, random):
    V, F = mesh
    lap = build_quietly(V, F, intrinsic_delaunay=intrinsic_delaunay)
    if lap is None:
        return
    perm = np.array(random.sample(range(len(V)), len(V)))
    inverse = np.argsort(perm)
    faces = np.array(random.sample(range(len(F)), len(F)))
    relabelled = build_quietly(V[perm], inverse[F[faces]], intrinsic_delaunay=intrinsic_delaunay)
    W, W2 = lap.stiffness.toarray(), relabelled.stiffness.toarray()
    np.testing.assert_allclose(W2, W[np.ix_(perm, perm)], rtol=0, atol=1e-9 * np.abs(W).max())
    np.testing.assert_allclose(relabelled.mass, lap.mass[perm], rtol=1e-9)


@PROPERTY_SETTINGS
@given(small_meshes(), st.booleans(), st.integers(0, 2**32 - 1), st.floats(1e-3, 1e3))
def test_rigid_motions_change_nothing_and_scaling_scales_only_the_mass(
    mesh, intrinsic_delaunay, seed, scale
):
    V, F = mesh
    lap = build_quietly(V, F, intrinsic_delaunay=intrinsic_delaunay)
    if lap is None:
        return
    rotation, shift = rigid_motion(seed)
    moved = build_quietly(V @ rotation.T + shift, F, intrinsic_delaunay=intrinsic_delaunay)
    scaled = build_quietly(scale * V, F, intrinsic_delaunay=intrinsic_delaunay)
    W = lap.stiffness.toarray()
    atol = 1e-7 * np.abs(W).max()
    np.testing.assert_allclose(moved.stiffness.toarray(), W, rtol=0, atol=atol)
    np.testing.assert_allclose(moved.mass, lap.mass, rtol=1e-7, atol=1e-7 * lap.mass.max())
    # The cotangent weights of a 2-manifold are scale-invariant; areas scale as scale^2.
    np.testing.assert_allclose(scaled.stiffness.toarray(), W, rtol=0, atol=1e-9 * np.abs(W).max())
    np.testing.assert_allclose(scaled.mass, scale**2 * lap.mass, rtol=1e-9)


def random_mesh_input(rng):
    """A (V, F) pair, valid or broken in one of the ways a caller might break it."""
    n_vertices = int(rng.integers(1, 8))
    V = random_positions(rng, n_vertices)
    F = rng.integers(0, n_vertices, size=(int(rng.integers(1, 7)), 3))
    damage = rng.integers(8)
    if damage == 0:
        F[rng.integers(len(F)), rng.integers(3)] = rng.choice([-1, n_vertices, 2**40])
    elif damage == 1:
        F = F.astype(rng.choice([float, np.uint8, bool]))
    elif damage == 2:
        F = F[:, :2] if rng.random() < 0.5 else F[:0]
    mollify = float(rng.choice([0.0, 1e-5, 1e-2]))
    return V, F, mollify


def test_fuzz_mesh_builder_raises_cleanly_or_returns_a_valid_operator():
    outcomes = fuzz(
        lambda V, F, mollify: cotangent_laplacian((V, F), mollify=mollify),
        random_mesh_input, assert_valid_laplacian, count=400, seed=2024,
    )
    assert min(outcomes.values()) > 40
