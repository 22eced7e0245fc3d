"""The cotangent Laplacian of a triangle mesh."""

import numbers
import os
import warnings

import numpy as np
import scipy.sparse as sp

from ._laplacian import Laplacian
from ._shapes import read_mesh
from ._validation import check_vertices_faces

__all__ = ["cotangent_laplacian"]

# Bound on |cot| of any triangle corner. The doubled area of a triangle is
# floored at (l0^2 + l1^2 + l2^2) / (2 * _MAX_COT), which keeps every cotangent
# within +-_MAX_COT (since 2 l_a l_b <= l0^2 + l1^2 + l2^2) and leaves a
# triangle's contribution positive semidefinite; only triangles with an angle
# below about 1e-8 radians are affected.
_MAX_COT = 1e8

_MASS_TYPES = ("voronoi", "barycentric")

# An interior edge is flipped when cot(alpha) + cot(beta) is below minus this
# fraction of the scale of their rounding (the sum over the edge's two triangles
# of (a^2 + b^2 + c^2) / (4 area), at least |cot(alpha)| + |cot(beta)|), so that
# rounding neither flips an edge back and forth (on needle triangles) nor decides a
# tie (four points on a circle, where both diagonals are Delaunay); the rounds are
# bounded (each flips an edge).
_FLIP_TOLERANCE = 1e-12
_MAX_FLIP_ROUNDS = 100_000

# The extent of a mesh whose squared lengths and areas are normal doubles, with room
# for the sums and products of its geometry.
_EXTENT_RANGE = (2.0**-400, 2.0**400)

# A vertex used by no face gets this fraction of the mean vertex mass: it is a
# connected component of its own, and barely weighs in inner products.
_UNUSED_MASS = 1e-8


def _is_open3d(mesh, attributes):
    """True for an open3d object with ``attributes``, without importing open3d."""
    module = type(mesh).__module__ or ""
    return module.split(".")[0] == "open3d" and all(hasattr(mesh, a) for a in attributes)


def _library(mesh):
    """The top-level package that defines the type of ``mesh`` ("" for builtins)."""
    return (type(mesh).__module__ or "").split(".")[0]


def _meshio_triangles(mesh):
    """The triangles of a ``meshio.Mesh`` (all its "triangle" cell blocks)."""
    blocks = [np.asarray(block.data) for block in mesh.cells if block.type == "triangle"]
    if not blocks:
        kinds = sorted({block.type for block in mesh.cells})
        raise ValueError(f"the meshio mesh has no triangle cells (it has {kinds}); "
                         "triangulate it first.")
    return np.vstack(blocks)


def _pyvista_triangles(mesh):
    """The triangles of a ``pyvista.PolyData`` from its padded ``faces`` array."""
    faces = np.asarray(mesh.faces)
    if faces.size == 0 or faces.size % 4 or np.any(faces.reshape(-1, 4)[:, 0] != 3):
        raise ValueError("the pyvista mesh has faces that are not triangles; call "
                         "mesh.triangulate() first.")
    return faces.reshape(-1, 4)[:, 1:]


def _read_geometry(mesh):
    """Return ``(V, F)`` as given (unvalidated) from any accepted mesh input."""
    library = _library(mesh)
    if library == "trimesh" and hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if library == "meshio" and hasattr(mesh, "points") and hasattr(mesh, "cells"):
        return np.asarray(mesh.points), _meshio_triangles(mesh)
    if library == "pyvista" and hasattr(mesh, "points") and hasattr(mesh, "faces"):
        return np.asarray(mesh.points), _pyvista_triangles(mesh)
    if isinstance(mesh, (str, os.PathLike)):
        return read_mesh(mesh)
    if _is_open3d(mesh, ("vertices", "triangles")):  # open3d.geometry.TriangleMesh
        return np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if _is_open3d(mesh, ("vertex", "triangle")):  # open3d.t.geometry.TriangleMesh
        return mesh.vertex.positions.numpy(), mesh.triangle.indices.numpy()
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        return mesh
    raise TypeError(
        "mesh must be a (V, F) pair of arrays, an open3d TriangleMesh, a trimesh.Trimesh, "
        "a meshio.Mesh, a pyvista.PolyData or a path to an .obj, .off or .ply file, got "
        f"{type(mesh).__name__}."
    )


def _warn_coincident(V):
    """Warn when two vertices have exactly the same position."""
    order = np.lexsort(V.T)
    sorted_V = V[order]
    same = np.all(sorted_V[1:] == sorted_V[:-1], axis=1)
    if same.any():
        k = int(np.flatnonzero(same)[0])
        first, second = sorted(order[k : k + 2])
        warnings.warn(
            f"{int(same.sum())} vertices share their position with an earlier vertex (first: "
            f"vertices {first} and {second}). They are kept as distinct vertices, so the "
            "surface is cut where they are unless they share a face; merge them first if "
            "they are one point of the surface.",
            UserWarning,
            stacklevel=3,
        )


def _edges(V, F):
    """Edge vectors and lengths: edge ``c`` of a face is opposite its corner ``c``.

    Corner ``c`` of face ``f`` is vertex ``F[f, c]``; its opposite edge joins
    ``F[f, c + 1]`` and ``F[f, c + 2]`` (indices mod 3). Returns the three
    (n_faces, 3) arrays of edge vectors and the (n_faces, 3) lengths.
    """
    P0, P1, P2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vectors = (P2 - P1, P0 - P2, P1 - P0)
    return vectors, np.column_stack([np.sqrt(np.einsum("fi,fi->f", e, e)) for e in vectors])


def _mollification(lengths, mollify):
    """The length ``epsilon`` to add to every edge, and the faces that need it.

    Every triangle then satisfies each triangle inequality with a margin of
    at least ``mollify`` times the mean edge length (Sharp & Crane 2020,
    section 4.5); ``epsilon`` is 0 if they all do already.
    """
    margin = lengths.sum(axis=1) - 2 * lengths.max(axis=1)
    delta = mollify * lengths.mean()
    needy = margin < delta
    return (float(delta - margin.min()) if needy.any() else 0.0), needy


def _law_of_cosines(p, q, o):
    """``|p| |q| cos(angle between p and q)`` in a triangle with third side ``o``.

    That is ``(p^2 + q^2 - o^2) / 2``, computed as ``((a - o)(a + o) + b^2) / 2``
    with ``a = max(p, q)`` and ``b = min(p, q)``: ``a - o`` is exact where it
    is small, so that the angles next to a short edge keep their accuracy.
    """
    a, b = np.maximum(p, q), np.minimum(p, q)
    return 0.5 * ((a - o) * (a + o) + b * b)


def _corner_geometry(lengths, vectors=None):
    """Per-corner cotangents, squared opposite edge lengths and triangle areas.

    From the edge ``vectors`` of :func:`_edges` where given; otherwise from
    the edge lengths alone (the intrinsic geometry, Kahan's form of Heron's
    formula for the area), which is less accurate for needles thinner than
    about ``1e-8`` of their length. Returns (n_faces, 3) arrays of
    cotangents, squared lengths and obtuse-corner flags, and the (n_faces,)
    areas.
    """
    squared = lengths * lengths
    if vectors is None:
        dots = _law_of_cosines(lengths[:, [1, 2, 0]], lengths[:, [2, 0, 1]], lengths)
        c, b, a = np.sort(lengths, axis=1).T  # a >= b >= c
        product = (a + (b + c)) * (c - (a - b)) * (c + (a - b)) * (a + (b - c))
        double_area = 0.5 * np.sqrt(np.maximum(product, 0.0))
    else:
        e = vectors
        dots = -np.column_stack(
            [np.einsum("fi,fi->f", e[(c + 1) % 3], e[(c + 2) % 3]) for c in range(3)]
        )
        cross = np.cross(e[1], e[2])
        double_area = np.sqrt(np.einsum("fi,fi->f", cross, cross))
    floor = squared.sum(axis=1) * (0.5 / _MAX_COT)
    safe = np.maximum(double_area, floor)
    safe[safe == 0] = 1.0  # all three corners at one point: every dot product is 0
    cot = dots / safe[:, None]
    return cot, squared, 0.5 * double_area, dots < 0


def _interior_edges(F):
    """The edges with exactly two triangle sides, as pairs of face corners.

    Returns ``(fa, ca, fb, cb)``: edge ``e`` is opposite corner ``ca[e]`` of
    face ``fa[e]`` and corner ``cb[e]`` of face ``fb[e]`` (an edge of one
    face, or of three or more, is not listed).
    """
    n_vertices = int(F.max()) + 1
    heads, tails = F[:, [1, 2, 0]].ravel(), F[:, [2, 0, 1]].ravel()
    key = np.minimum(heads, tails).astype(np.int64) * n_vertices + np.maximum(heads, tails)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    start = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
    count = np.diff(np.r_[start, key.size])
    pairs = start[count == 2]
    a, b = order[pairs], order[pairs + 1]
    return a // 3, a % 3, b // 3, b % 3


def _flip_to_intrinsic_delaunay(F, lengths):
    """Flip edges until every interior edge is Delaunay (intrinsically).

    An edge with two triangle sides whose opposite angles sum to more than pi
    (``cot(alpha) + cot(beta) < 0``) is replaced by the other diagonal of its
    two triangles, laid out flat, with the length of that diagonal; no vertex
    moves. Each round flips a set of such edges with no face in common, most
    non-Delaunay first, so that every round makes progress. Returns the new
    faces and lengths, and the number of flips.
    """
    F, lengths = F.copy(), lengths.copy()
    n_flips = 0
    for _ in range(_MAX_FLIP_ROUNDS):
        cot, squared, area, _ = _corner_geometry(lengths)
        fa, ca, fb, cb = _interior_edges(F)
        total = cot[fa, ca] + cot[fb, cb]
        # The scale of a triangle's cotangents' rounding, (a^2 + b^2 + c^2) / (4 area):
        # at least each |cot| and sqrt(3), and large for a needle, whose cotangents
        # are differences of nearly equal terms.
        spread = squared.sum(axis=1)
        floor = np.maximum(spread / _MAX_COT, np.finfo(float).tiny)  # as the cotangents'
        conditioning = spread / np.maximum(4 * area, floor)
        scale = conditioning[fa] + conditioning[fb]
        flip = (total < -_FLIP_TOLERANCE * scale) & (fa != fb)
        flip &= F[fa, ca] != F[fb, cb]
        if not flip.any():
            return F, lengths, n_flips
        fa, ca, fb, cb, total = fa[flip], ca[flip], fb[flip], cb[flip], total[flip]
        # Flip the most non-Delaunay edges whose faces no better candidate claims.
        rank = np.empty(fa.size, dtype=np.intp)
        rank[np.argsort(total, kind="stable")] = np.arange(fa.size)
        claim = np.full(F.shape[0], fa.size)
        np.minimum.at(claim, fa, rank)
        np.minimum.at(claim, fb, rank)
        take = (claim[fa] == rank) & (claim[fb] == rank)
        fa, ca, fb, cb = fa[take], ca[take], fb[take], cb[take]
        # Face fa is (k, i, j) from corner ca on, face fb holds i, j and l at corner cb.
        k, i, j, l = F[fa, ca], F[fa, (ca + 1) % 3], F[fa, (ca + 2) % 3], F[fb, cb]
        d, jk, ik = lengths[fa, ca], lengths[fa, (ca + 1) % 3], lengths[fa, (ca + 2) % 3]
        i_next = F[fb, (cb + 1) % 3] == i
        corner_i = np.where(i_next, (cb + 1) % 3, (cb + 2) % 3)
        corner_j = np.where(i_next, (cb + 2) % 3, (cb + 1) % 3)
        jl, il = lengths[fb, corner_i], lengths[fb, corner_j]
        # Lay the two triangles out with i at (0, 0), j at (d, 0), k above and l
        # below; the heights from the (accurate) areas, not from Pythagoras.
        xk, xl = _law_of_cosines(d, ik, jk) / d, _law_of_cosines(d, il, jl) / d
        yk, yl = 2 * area[fa] / d, 2 * area[fb] / d
        kl = np.hypot(xk - xl, yk + yl)
        F[fa], lengths[fa] = np.column_stack([k, i, l]), np.column_stack([il, kl, ik])
        F[fb], lengths[fb] = np.column_stack([l, j, k]), np.column_stack([jk, kl, jl])
        n_flips += fa.size
    raise RuntimeError(
        f"the intrinsic Delaunay flips did not finish in {_MAX_FLIP_ROUNDS} rounds."
    )


def _voronoi_mass_corners(cot, squared, area, obtuse):
    """Mixed Voronoi area of each corner (Meyer et al. 2003, Fig. 4)."""
    # Non-obtuse triangle: (|e_ab|^2 cot c + |e_ac|^2 cot b) / 8 at corner a,
    # where e_ab is the edge opposite corner c and e_ac the one opposite b.
    weighted = squared * cot
    voronoi = (weighted[:, [2, 0, 1]] + weighted[:, [1, 2, 0]]) / 8.0
    has_obtuse = obtuse.any(axis=1)
    fallback = np.where(obtuse, 0.5, 0.25) * area[:, None]
    return np.where(has_obtuse[:, None], fallback, voronoi)


def _assemble(n_vertices, F, lengths, vectors, mass):
    """Stiffness (CSR) and lumped mass of a validated mesh (see _corner_geometry)."""
    cot, squared, area, obtuse = _corner_geometry(lengths, vectors)
    if mass == "voronoi":
        corner_mass = _voronoi_mass_corners(cot, squared, area, obtuse)
    else:
        corner_mass = np.repeat(area[:, None] / 3.0, 3, axis=1)
    lumped = np.bincount(F.ravel(), weights=corner_mass.ravel(), minlength=n_vertices)

    # Edge opposite corner c joins F[:, c + 1] and F[:, c + 2], weight cot / 2.
    index = np.int32 if n_vertices < np.iinfo(np.int32).max else np.intp
    heads = F[:, [1, 2, 0]].ravel().astype(index)
    tails = F[:, [2, 0, 1]].ravel().astype(index)
    weights = 0.5 * cot.ravel()
    diagonal = np.bincount(heads, weights, n_vertices) + np.bincount(tails, weights, n_vertices)
    diagonal_index = np.arange(n_vertices, dtype=index)
    rows = np.concatenate([heads, tails, diagonal_index])
    cols = np.concatenate([tails, heads, diagonal_index])
    data = np.concatenate([-weights, -weights, diagonal])
    stiffness = sp.csr_matrix((data, (rows, cols)), shape=(n_vertices, n_vertices))
    return stiffness, lumped


def cotangent_laplacian(mesh, *, mass="voronoi", mollify=1e-5, intrinsic_delaunay=False):
    """The cotangent Laplacian of a triangle mesh.

    Builds the weak-form Laplace-Beltrami operator of the piecewise-linear
    finite element method: the cotangent stiffness matrix ``W`` (positive
    semidefinite) and a lumped mass, as used by Aflalo and Kimmel (eq. 5.5).

    Parameters
    ----------
    mesh : (V, F) tuple, mesh object, str or path-like
        The surface. Either a pair of arrays ``V`` of shape (n_vertices, 3)
        (float) and ``F`` of shape (n_faces, 3) (integer vertex indices); an
        ``open3d.geometry.TriangleMesh`` (or ``open3d.t.geometry.TriangleMesh``),
        a ``trimesh.Trimesh``, a ``meshio.Mesh`` (its triangle cells) or a
        ``pyvista.PolyData`` of triangles, read by their attributes (none of
        these libraries is imported); or the path of an ``.obj``, ``.off`` or
        ``.ply`` file, read with :func:`skrpca.read_mesh` in the file's vertex
        order.
    mass : {"voronoi", "barycentric"}, default="voronoi"
        The lumped mass. ``"voronoi"`` is the mixed Voronoi area of Meyer et
        al. (2003): the Voronoi area of each corner of a non-obtuse triangle,
        and half the triangle's area at an obtuse corner and a quarter at the
        other two corners of an obtuse triangle (libigl's
        ``MASSMATRIX_TYPE_VORONOI``). ``"barycentric"`` gives each vertex a
        third of the area of every triangle around it. Either way the masses
        sum to the surface area.
    mollify : float in [0, 1], default=1e-5
        Intrinsic mollification (Sharp & Crane 2020): where a triangle's
        inequality ``l_a + l_b > l_c`` holds with a margin below ``delta =
        mollify * (mean edge length)``, the same ``epsilon`` is added to the
        length of every edge, so that each triangle has a margin of at least
        ``delta``; the operator is then built from the edge lengths. A mesh
        with no such triangle is left as it is (the result equals that of
        ``mollify=0``). ``0`` turns it off: degenerate triangles then get
        clamped cotangents (see Notes), which are positive semidefinite but
        can be too ill-conditioned for the solvers.
    intrinsic_delaunay : bool, default=False
        Build the operator on the intrinsic Delaunay triangulation of the
        surface (Bobenko & Springborn 2007): edges whose opposite angles sum
        to more than pi are flipped, within the surface and without moving a
        vertex, until none is left, so that every weight of an edge shared by
        two triangles is nonnegative (``W`` is then an M-matrix on a closed
        manifold mesh). Edges of one triangle (boundary) or of three or more
        (non-manifold, including repeated edges that flips create) are not
        flipped. A Delaunay mesh is left as it is. The stiffness equals
        libigl's ``intrinsic_delaunay_cotmatrix`` (negated); the mass is
        taken on the flipped triangles. It guarantees the sign of the
        weights, not a more accurate spectrum.

    Returns
    -------
    laplacian : Laplacian
        ``Laplacian(W, mass)`` with one vertex per row of ``V``.

    Raises
    ------
    TypeError
        If ``mesh`` is of an unsupported type, ``F`` is not integer,
        ``mollify`` is not a real number or ``intrinsic_delaunay`` not a bool.
    ValueError
        If ``V`` or ``F`` have the wrong shape, ``V`` is not finite or spans
        more than ``2**400`` or less than ``2**-400`` (rescale it), a face
        index is out of range, every face repeats a vertex or has all its
        vertices at one point, ``mollify`` is outside ``[0, 1]``, or (with
        ``mollify=0``) a vertex is used only by triangles of zero area. Also
        if a mesh file has an unsupported extension or cannot be parsed.
    FileNotFoundError
        If ``mesh`` is a path to no file.
    RuntimeError
        If the intrinsic Delaunay flips do not finish in 100,000 rounds (a
        guard against a loop; every round flips at least one edge).

    Warns
    -----
    UserWarning
        If triangles were mollified, faces that repeat a vertex index were
        left out, vertices are used by no face, or vertices share a position.

    See Also
    --------
    knn_laplacian : An operator for point clouds.
    Laplacian : The (stiffness, mass) pair.

    Notes
    -----
    For an edge ``ij`` with opposite angles ``alpha`` and ``beta`` (one of
    them on a boundary edge),

    ``W[i, j] = -(cot(alpha) + cot(beta)) / 2`` and
    ``W[i, i] = -sum_{j != i} W[i, j]``,

    so ``W`` is symmetric with zero row sums, ``u @ W @ u`` is the Dirichlet
    energy of the piecewise-linear interpolant of ``u``, and ``W`` equals
    ``-igl.cotmatrix(V, F)``. ``W`` is positive semidefinite on any mesh;
    its entries are nonnegative off the diagonal only where the mesh is
    Delaunay. The eigenpairs of ``W v = lambda diag(mass) v`` approximate
    those of the Laplace-Beltrami operator.

    The matrix is assembled in one vectorized pass over the three corners of
    every triangle. Real geometry is accepted as it is:

    - Triangles of zero or nearly zero area (slivers, needles, the zero-area
      face of a T-junction) are mollified by default, with a warning: every
      vertex then gets a positive mass, and the weights stay below about
      ``1 / sqrt(mollify)`` on a flat sliver and ``1 / mollify`` on a needle
      whose shortest edge is shorter than ``mollify`` times the mean edge. Without mollification the doubled area
      is floored at ``(l0**2 + l1**2 + l2**2) / 2e8`` (the ``l`` are its
      edge lengths), which clamps every cotangent to ``[-1e8, 1e8]`` and
      keeps the triangle's contribution positive semidefinite.
    - Faces that repeat a vertex index are left out, with a warning.
    - Vertices used by no face are kept (vertex ``i`` must stay column ``i``
      of the data), with a warning: each is a connected component of its
      own, with a mass of ``1e-8`` times the mean vertex mass.
    - Vertices at the same position are kept as distinct vertices, with a
      warning: unless they share a face, the surface is cut there.
    - Non-manifold edges, open boundaries (natural, Neumann, boundary
      conditions) and several connected components need nothing special;
      each component adds one constant function to the null space of ``W``.
    - The orientation of the faces does not matter.

    References
    ----------
    .. [1] U. Pinkall and K. Polthier, "Computing discrete minimal surfaces
       and their conjugates", Experimental Mathematics 2(1), 1993.
    .. [2] M. Meyer, M. Desbrun, P. Schroeder and A. H. Barr, "Discrete
       differential-geometry operators for triangulated 2-manifolds",
       Visualization and Mathematics III, 2003.
    .. [3] Y. Aflalo and R. Kimmel, "Regularized principal component
       analysis", Chinese Annals of Mathematics, Series B 38(1), 2017.
    .. [4] N. Sharp and K. Crane, "A Laplacian for nonmanifold triangle
       meshes", Computer Graphics Forum 39(5), 2020.
    .. [5] A. I. Bobenko and B. A. Springborn, "A discrete Laplace-Beltrami
       operator for simplicial surfaces", Discrete & Computational Geometry
       38(4), 2007.

    Examples
    --------
    A right isosceles triangle: the cotangent of its 45 degree angles is 1,
    of its right angle 0.

    >>> import numpy as np
    >>> from skrpca import cotangent_laplacian
    >>> V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    >>> F = np.array([[0, 1, 2]])
    >>> lap = cotangent_laplacian((V, F))
    >>> lap.stiffness.toarray()
    array([[ 1. , -0.5, -0.5],
           [-0.5,  0.5,  0. ],
           [-0.5,  0. ,  0.5]])
    >>> lap.mass
    array([0.25 , 0.125, 0.125])
    """
    if not isinstance(mass, str) or mass not in _MASS_TYPES:
        raise ValueError(f"mass must be one of {_MASS_TYPES}, got {mass!r}.")
    if isinstance(mollify, (bool, np.bool_)) or not isinstance(mollify, numbers.Real):
        raise TypeError(f"mollify must be a real number, got {type(mollify).__name__}.")
    if not 0 <= mollify <= 1:
        raise ValueError(f"mollify must be in [0, 1], got {mollify!r}.")
    if not isinstance(intrinsic_delaunay, (bool, np.bool_)):
        raise TypeError(
            f"intrinsic_delaunay must be True or False, got {type(intrinsic_delaunay).__name__}."
        )
    V, F = check_vertices_faces(*_read_geometry(mesh))
    n_vertices = V.shape[0]
    _warn_coincident(V)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    if repeated.all():
        raise ValueError(
            "every face repeats a vertex index (as [0, 0, 1] does): the mesh has no triangle."
        )
    if repeated.any():
        warnings.warn(
            f"{int(repeated.sum())} faces repeat a vertex index (first: face "
            f"{int(np.flatnonzero(repeated)[0])}) and were left out: they are no triangles.",
            UserWarning,
            stacklevel=2,
        )
    faces = np.flatnonzero(~repeated)  # the caller's index of each face kept
    F = F[faces]
    extent = float(np.ptp(V, axis=0).max(initial=0.0))
    if extent > 0 and not _EXTENT_RANGE[0] < extent < _EXTENT_RANGE[1]:
        raise ValueError(
            f"the mesh is {extent:.3g} across: the squares of its lengths (its areas) "
            "leave the range of double precision. Rescale it first, e.g. "
            "V / np.abs(V).max().")
    # The geometry in units of a power of two near the extent: exact, so the weights
    # (which have no units) and the masses (scaled back) are the same bits as in the
    # caller's units, and the squared areas of the cotangents stay normal doubles.
    unit = 2.0 ** np.round(np.log2(extent)) if extent > 0 else 1.0
    V = V / unit
    vectors, lengths = _edges(V, F)
    if lengths.max() == 0:
        raise ValueError("all vertices of every face are at one position: the mesh has no area.")
    if mollify > 0:
        epsilon, needy = _mollification(lengths, mollify)
        if epsilon > 0:
            warnings.warn(
                f"{int(needy.sum())} triangles are degenerate or nearly so (first: face "
                f"{int(faces[needy][0])}): a triangle inequality holds with a margin below "
                f"mollify={mollify:g} times the mean edge length. Every edge was lengthened "
                f"by {epsilon * unit:.3g} (intrinsic mollification), so that all hold with "
                "that margin. If these are well-shaped triangles of a finely graded mesh, "
                "much smaller than its typical ones, pass mollify=0 to keep their lengths.",
                UserWarning,
                stacklevel=2,
            )
            lengths, vectors = lengths + epsilon, None
    if intrinsic_delaunay:
        F, lengths, n_flips = _flip_to_intrinsic_delaunay(F, lengths)
        if n_flips:
            vectors = None
    stiffness, lumped = _assemble(n_vertices, F, lengths, vectors, mass)
    lumped *= unit * unit
    used = np.bincount(F.ravel(), minlength=n_vertices) > 0
    if not used.all():
        unused = np.flatnonzero(~used)
        warnings.warn(
            f"{unused.size} of the {n_vertices} vertices are used by no face (first: vertex "
            f"{unused[0]}): each is a connected component of its own, with a mass of "
            f"{_UNUSED_MASS:g} times the mean vertex mass. Remove them to avoid this, e.g. "
            "used = np.unique(F); V, F = V[used], np.searchsorted(used, F).",
            UserWarning,
            stacklevel=2,
        )
        lumped[unused] = _UNUSED_MASS * lumped[used].mean()
    if np.any(lumped <= 0):
        empty = np.flatnonzero(lumped <= 0)
        raise ValueError(
            f"{empty.size} vertices have zero area (first: vertex {empty[0]}): every triangle "
            "around them is degenerate (zero area). Use mollify > 0 (the default is 1e-5), or "
            "remove those triangles and vertices."
        )
    return Laplacian(stiffness, lumped)
