"""Shapes in many poses: stacking, grouping, reading and rigid alignment.

A *pose set* is one surface in several poses with one connectivity: an array
``vertices`` of shape ``(n_poses, n_vertices, 3)`` in which vertex ``i`` is the
same point of the body in every pose, and one ``faces`` array shared by all.
The estimator sees each coordinate of each pose as one function on the
vertices, as the paper does: ``poses_to_samples`` stacks the ``x``, ``y`` and
``z`` functions of every pose into the rows of ``X``.
"""

import os
import re
from numbers import Real
from pathlib import Path

import numpy as np
from sklearn.utils import Bunch

from ._io import read_ply
from ._validation import check_int

__all__ = [
    "patch_around",
    "poses_to_samples",
    "samples_to_poses",
    "pose_groups",
    "procrustes_align",
    "relative_rms_error",
    "read_mesh",
    "read_meshes",
]


def _check_pose(vertices, name="vertices", allow_missing=False):
    """Return the one pose ``vertices`` as a float (n_vertices, 3) array (see
    :func:`_check_poses`)."""
    shape = np.shape(vertices)
    if len(shape) != 2 or shape[1] != 3:
        raise ValueError(f"{name} must be one pose, of shape (n_vertices, 3), got {shape}.")
    return _check_poses(np.asarray(vertices)[np.newaxis], name, allow_missing)[0]


def _rectangular(value, name, shape):
    """``np.asarray(value)``, or a ``ValueError`` naming ``name`` where its rows differ in
    length (poses of different vertex counts, say)."""
    try:
        return np.asarray(value)
    except ValueError:
        raise ValueError(f"{name} must be an array of shape {shape}; its parts differ in "
                         "length (poses of different vertex counts?).") from None


def _check_poses(vertices, name="vertices", allow_missing=False, hint=""):
    """Return ``vertices`` as a finite float (n_poses, n_vertices, 3) array
    (NaN allowed with ``allow_missing``; ``hint`` ends the message about NaN)."""
    array = _rectangular(vertices, name, "(n_poses, n_vertices, 3)")
    if array.dtype == object or not np.issubdtype(array.dtype, np.number):
        raise TypeError(f"{name} must hold real numbers, got dtype {array.dtype}.")
    if np.iscomplexobj(array):
        raise TypeError(f"{name} must be real, got complex dtype {array.dtype}.")
    if array.ndim != 3 or array.shape[2] != 3:
        hint = " (for a single pose use vertices[np.newaxis])" if array.ndim == 2 else ""
        raise ValueError(
            f"{name} must have shape (n_poses, n_vertices, 3), got {array.shape}{hint}."
        )
    if array.shape[0] == 0 or array.shape[1] == 0:
        raise ValueError(f"{name} must hold at least one pose and one vertex, got {array.shape}.")
    if not np.issubdtype(array.dtype, np.floating):
        array = array.astype(np.float64)
    if allow_missing:
        if np.any(np.isinf(array)):
            raise ValueError(f"{name} has infinite coordinates (NaN marks a missing value).")
    elif not np.all(np.isfinite(array)):
        finite = np.all(np.isfinite(array), axis=2)
        pose, vertex = (int(a[0]) for a in np.nonzero(~finite))
        if np.any(np.isinf(array)):
            raise ValueError(f"{name} has infinite coordinates (first at vertex {vertex} of "
                             f"pose {pose}).")
        raise ValueError(f"{name} has NaN coordinates (first at vertex {vertex} of pose "
                         f"{pose}){hint}.")
    return array


def _check_weights(weights, n_vertices):
    """Return nonnegative per-vertex weights with a positive sum (ones if None)."""
    if weights is None:
        return np.ones(n_vertices)
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (n_vertices,):
        raise ValueError(
            f"weights must have shape ({n_vertices},), one per vertex, got {weights.shape}."
        )
    if not np.all(np.isfinite(weights)) or np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError("weights must be finite, nonnegative and not all zero.")
    return weights


def poses_to_samples(vertices, *, allow_missing=False):
    """Stack the coordinate functions of each pose into the rows of ``X``.

    Row ``3 * p + c`` of ``X`` is coordinate ``c`` (``x``, ``y``, ``z``) of
    pose ``p`` as a function on the vertices, so that ``X`` has the layout
    ``(n_samples, n_features) == (3 * n_poses, n_vertices)`` that
    :class:`RegularizedPCA` expects: the paper's set-up, where the ``X``,
    ``Y`` and ``Z`` coordinates of the shapes are the training vectors.
    Fit these rows with ``center=False`` (a column mean would mix ``x`` with
    ``y``) and the surface's operator as ``laplacian`` (the default chain
    over the vertex order is not the surface).

    Parameters
    ----------
    vertices : array-like of shape (n_poses, n_vertices, 3)
        One surface in several poses, with one connectivity.
    allow_missing : bool, default=False
        Accept ``NaN`` coordinates, which mark vertices that are not
        observed (a partial scan): the rows then go to
        :meth:`RegularizedPCA.complete`.

    Returns
    -------
    X : ndarray of shape (3 * n_poses, n_vertices)
        The coordinate functions, pose by pose: ``x``, ``y``, ``z`` of pose 0,
        then of pose 1, and so on.

    See Also
    --------
    samples_to_poses : The inverse.
    pose_groups : The pose of each row, for cross-validation by pose.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import poses_to_samples
    >>> vertices = np.arange(12.0).reshape(2, 2, 3)  # 2 poses, 2 vertices
    >>> poses_to_samples(vertices)
    array([[ 0.,  3.],
           [ 1.,  4.],
           [ 2.,  5.],
           [ 6.,  9.],
           [ 7., 10.],
           [ 8., 11.]])
    """
    if not isinstance(allow_missing, (bool, np.bool_)):
        raise TypeError(f"allow_missing must be True or False, got {allow_missing!r}.")
    vertices = _check_poses(
        vertices, allow_missing=allow_missing,
        hint="; if NaN marks vertices that are not observed (a partial scan), pass "
             "allow_missing=True and fill the rows with RegularizedPCA.complete")
    n_poses, n_vertices, _ = vertices.shape
    return np.ascontiguousarray(vertices.transpose(0, 2, 1)).reshape(3 * n_poses, n_vertices)


def samples_to_poses(X):
    """Turn rows of coordinate functions back into poses.

    The inverse of :func:`poses_to_samples`: rows ``3 p``, ``3 p + 1`` and
    ``3 p + 2`` of ``X`` become the ``x``, ``y`` and ``z`` coordinates of pose
    ``p``. Use it on the output of ``inverse_transform`` to get reconstructed
    shapes.

    Parameters
    ----------
    X : array-like of shape (3 * n_poses, n_vertices)
        Coordinate functions, three rows a pose.

    Returns
    -------
    vertices : ndarray of shape (n_poses, n_vertices, 3)
        The poses.

    See Also
    --------
    poses_to_samples : The inverse.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import poses_to_samples, samples_to_poses
    >>> vertices = np.random.default_rng(0).normal(size=(4, 10, 3))
    >>> np.array_equal(samples_to_poses(poses_to_samples(vertices)), vertices)
    True
    """
    X = _rectangular(X, "X", "(3 * n_poses, n_vertices)")
    if X.dtype == object or not np.issubdtype(X.dtype, np.number) or np.iscomplexobj(X):
        raise TypeError(f"X must hold real numbers, got dtype {X.dtype}.")
    if X.ndim != 2:
        raise ValueError(f"X must be 2-D of shape (3 * n_poses, n_vertices), got {X.shape}.")
    if X.shape[0] == 0 or X.shape[0] % 3 != 0:
        raise ValueError(
            f"X must have a positive multiple of 3 rows (x, y and z of each pose), "
            f"got {X.shape[0]}."
        )
    n_rows, n_vertices = X.shape
    return np.ascontiguousarray(X.reshape(n_rows // 3, 3, n_vertices).transpose(0, 2, 1))


def patch_around(vertices, center, fraction=0.15):
    """The vertices nearest to one vertex: a patch to hide from a pose.

    Parameters
    ----------
    vertices : array-like of shape (n_vertices, 3)
        One pose.
    center : int
        The vertex the patch is centred on.
    fraction : float, default=0.15
        The fraction of the vertices in the patch, in ``(0, 1]``.

    Returns
    -------
    mask : ndarray of shape (n_vertices,), dtype bool
        ``True`` on the ``ceil(fraction * n_vertices)`` vertices nearest to
        ``center`` (Euclidean distance; ties broken by index).

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import patch_around
    >>> vertices = np.array([[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [0.5, 0, 0]])
    >>> patch_around(vertices, 0, fraction=0.5)
    array([ True, False, False,  True])
    """
    vertices = _check_pose(vertices)
    n_vertices = len(vertices)
    center = check_int(center, "center", minimum=0, maximum=n_vertices - 1)
    if isinstance(fraction, bool) or not isinstance(fraction, Real):
        raise TypeError(f"fraction must be a number in (0, 1], got {fraction!r}.")
    fraction = float(fraction)
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}.")
    # Less what the product can round up by: 0.07 * 100 is 7.000000000000001.
    size = max(1, int(np.ceil(fraction * n_vertices - 4 * np.finfo(float).eps * n_vertices)))
    distances = np.linalg.norm(vertices - vertices[center], axis=1)
    mask = np.zeros(n_vertices, dtype=bool)
    mask[np.argsort(distances, kind="stable")[:size]] = True
    return mask


def pose_groups(n_poses):
    """The pose of each row of ``poses_to_samples``, for cross-validation.

    The three rows of one pose are not independent samples: a fold that
    trains on the ``x`` and ``y`` of a pose and tests on its ``z`` leaks the
    pose. Pass this vector as ``groups`` to
    :class:`~sklearn.model_selection.GroupKFold` or
    :class:`~sklearn.model_selection.LeaveOneGroupOut` so that all rows of a
    pose stay in one fold.

    Parameters
    ----------
    n_poses : int
        Number of poses (``X.shape[0] // 3``).

    Returns
    -------
    groups : ndarray of shape (3 * n_poses,)
        ``groups[3 * p + c] == p``.

    Examples
    --------
    >>> from skrpca import pose_groups
    >>> pose_groups(3)
    array([0, 0, 0, 1, 1, 1, 2, 2, 2])

    Leave one pose out of a grid search over ``mu``:

    >>> import numpy as np
    >>> from sklearn.model_selection import LeaveOneGroupOut
    >>> X = np.zeros((9, 5))
    >>> [test.tolist() for _, test in LeaveOneGroupOut().split(X, groups=pose_groups(3))]
    [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
    """
    n_poses = check_int(n_poses, "n_poses", minimum=1)
    return np.repeat(np.arange(n_poses), 3)


def procrustes_align(vertices, reference=0, *, weights=None, return_transforms=False):
    """Rigidly align each pose to a reference pose (orthogonal Procrustes).

    Each pose is moved by the rotation and translation that minimize the
    weighted sum of squared distances to the reference,
    ``sum_i w_i ||R v_i + t - r_i||^2`` (Kabsch's solution: the SVD of the
    weighted cross-covariance, with the sign of the last singular vector
    flipped when needed so that ``R`` is a proper rotation, never a
    reflection). No scaling. Vertex ``i`` must be the same point in all poses.

    A partial pose, with ``NaN`` coordinates where a vertex is not observed
    (a scan in correspondence with the template), is aligned on the vertices
    observed in it and in the reference, and its missing vertices stay
    ``NaN``: align it, then fill it with :meth:`RegularizedPCA.complete`.

    Parameters
    ----------
    vertices : array-like of shape (n_poses, n_vertices, 3)
        The poses to align; ``NaN`` marks a vertex that is not observed.
    reference : int or array-like of shape (n_vertices, 3), default=0
        The index of the pose to align to, or the target coordinates
        (``NaN`` where not known).
    weights : array-like of shape (n_vertices,), default=None
        Nonnegative weights of the vertices, such as the lumped mass of a
        Laplacian (then the alignment minimizes the ``A``-weighted error).
        ``None`` weighs all vertices equally.
    return_transforms : bool, default=False
        Also return the rotations and translations.

    Returns
    -------
    aligned : ndarray of shape (n_poses, n_vertices, 3)
        ``aligned[p] = vertices[p] @ rotations[p].T + translations[p]``.
    rotations : ndarray of shape (n_poses, 3, 3)
        Proper rotations (determinant +1); only if ``return_transforms``.
    translations : ndarray of shape (n_poses, 3)
        Only if ``return_transforms``.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> from skrpca import procrustes_align
    >>> pose = np.random.default_rng(0).normal(size=(50, 3))
    >>> moved = pose @ Rotation.from_euler("z", 30, degrees=True).as_matrix().T + 5.0
    >>> aligned = procrustes_align(np.stack([pose, moved]))
    >>> bool(np.allclose(aligned[1], pose))
    True

    A partial scan: the vertices it misses stay missing.

    >>> moved[:20] = np.nan
    >>> aligned = procrustes_align(moved[np.newaxis], pose)[0]
    >>> bool(np.allclose(aligned[20:], pose[20:])), bool(np.isnan(aligned[:20]).all())
    (True, True)
    """
    vertices = _check_poses(vertices, allow_missing=True).astype(np.float64, copy=False)
    n_poses, n_vertices, _ = vertices.shape
    if isinstance(reference, (int, np.integer)) and not isinstance(reference, bool):
        if not -n_poses <= reference < n_poses:
            raise ValueError(
                f"reference index {reference} is out of range for {n_poses} poses."
            )
        target = vertices[reference]
    else:
        target = _check_pose(reference, "reference", allow_missing=True)
        if target.shape[0] != n_vertices:
            raise ValueError(
                f"reference must have shape ({n_vertices}, 3) like each pose, "
                f"got {target.shape}."
            )
    weights = _check_weights(weights, n_vertices)
    # A vertex counts for a pose where both it and the reference observe it.
    observed = np.all(~np.isnan(vertices), axis=2) & np.all(~np.isnan(target), axis=1)
    pose_weights = np.where(observed, weights, 0.0)
    counts = np.count_nonzero(pose_weights, axis=1)
    if np.any(counts < 3):
        pose = int(np.flatnonzero(counts < 3)[0])
        raise ValueError(
            f"pose {pose} has {counts[pose]} vertices with a positive weight observed in it "
            "and in the reference; a rigid alignment needs at least 3."
        )
    pose_weights /= pose_weights.sum(axis=1, keepdims=True)
    known = np.where(observed[:, :, np.newaxis], vertices, 0.0)
    target = np.where(np.isnan(target), 0.0, target)

    target_centroids = pose_weights @ target
    centroids = np.einsum("pv,pvc->pc", pose_weights, known)
    # Cross-covariance H_p = sum_i w_pi (v_i - c_p) (r_i - c_r)^T, one per pose.
    cross = np.einsum("pvi,pvj->pij",
                      (known - centroids[:, np.newaxis, :]) * pose_weights[:, :, None],
                      target[np.newaxis] - target_centroids[:, np.newaxis, :])
    u, _, vt = np.linalg.svd(cross)
    signs = np.sign(np.linalg.det(np.matmul(vt.transpose(0, 2, 1), u.transpose(0, 2, 1))))
    signs[signs == 0] = 1.0
    correction = np.ones((n_poses, 3))
    correction[:, 2] = signs
    rotations = np.matmul(vt.transpose(0, 2, 1) * correction[:, None, :], u.transpose(0, 2, 1))
    translations = target_centroids - np.einsum("pij,pj->pi", rotations, centroids)
    aligned = np.matmul(vertices, rotations.transpose(0, 2, 1)) + translations[:, None, :]
    if return_transforms:
        return aligned, rotations, translations
    return aligned


def relative_rms_error(vertices, reconstruction, mass=None):
    """Area-weighted RMS distance between poses, relative to their size.

    For each pose, ``sqrt(sum_i m_i ||v_i - r_i||^2 / sum_i m_i) / d``, where
    ``m`` is the lumped mass (area per vertex) and ``d`` the length of the
    diagonal of the pose's axis-aligned bounding box. This is the error of the
    demo's table: with ``m`` the mass of the Laplacian, it is the square root
    of the ``A``-weighted reconstruction error per unit area, in units of the
    shape's size, so that numbers compare across data sets.

    Parameters
    ----------
    vertices : array-like of shape (n_poses, n_vertices, 3) or (n_vertices, 3)
        The true poses.
    reconstruction : array-like of the same shape
        Their approximations.
    mass : array-like of shape (n_vertices,), default=None
        Vertex weights; ``None`` weighs all vertices equally.

    Returns
    -------
    error : ndarray of shape (n_poses,) or float
        The relative RMS error of each pose (a float for a single pose).

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import relative_rms_error
    >>> cube = np.array([[0, 0, 0], [1, 1, 1.0]])  # bounding-box diagonal sqrt(3)
    >>> round(relative_rms_error(cube, cube + [0.0, 0.0, np.sqrt(3) / 100]), 6)
    0.01
    """
    single = np.ndim(vertices) == 2
    truth = _check_pose(vertices)[np.newaxis] if single else _check_poses(vertices)
    approx = (_check_pose(reconstruction, "reconstruction")[np.newaxis] if single
              else _check_poses(reconstruction, "reconstruction"))
    if approx.shape != truth.shape:
        raise ValueError(
            f"reconstruction has shape {approx.shape[int(single):]}, "
            f"expected {truth.shape[int(single):]} like vertices."
        )
    weights = _check_weights(mass, truth.shape[1])
    truth = truth.astype(np.float64)
    extent = truth.max(axis=1) - truth.min(axis=1)
    # In units of each pose's largest extent, so that no square overflows or underflows.
    unit = extent.max(axis=1)
    if np.any(unit == 0):
        raise ValueError("a pose has a bounding box of zero size (all vertices coincide).")
    squared = np.sum(((truth - approx) / unit[:, None, None]) ** 2, axis=2)
    rms = np.sqrt(squared @ weights / weights.sum())
    error = rms / np.linalg.norm(extent / unit[:, None], axis=1)
    return float(error[0]) if single else error


# --- reading meshes ------------------------------------------------------------


def _fan(polygon):
    """Triangles of a convex polygon given by its vertex indices."""
    return [(polygon[0], polygon[k], polygon[k + 1]) for k in range(1, len(polygon) - 1)]


class MeshData(tuple):
    """What :func:`read_mesh` returns: the pair ``(vertices, faces)``, with
    the file's other per-vertex values as the attribute ``values``."""

    def __new__(cls, vertices, faces, values):
        self = super().__new__(cls, (vertices, faces))
        self.values = values
        return self

    def __getnewargs__(self):
        return (self[0], self[1], self.values)

    @property
    def vertices(self):
        return self[0]

    @property
    def faces(self):
        return self[1]


def _cut_short(path, number, line):
    return ValueError(
        f"{path}:{number}: could not read {line.strip()!r} (the file is truncated or "
        "malformed)."
    )


def _read_obj(path):
    vertices, faces, colours = [], [], []
    with open(path, encoding="utf-8-sig", errors="replace") as stream:
        for number, line in enumerate(stream, start=1):
            tokens = line.split("#", 1)[0].split()
            if not tokens:
                continue
            try:
                if tokens[0] == "v":
                    if len(tokens) < 4:
                        raise ValueError(f"{path}:{number}: a vertex needs 3 coordinates "
                                         "(the file is truncated or malformed).")
                    vertices.append([float(value) for value in tokens[1:4]])
                    if len(tokens) >= 7:  # the "v x y z r g b" extension
                        colours.append([float(value) for value in tokens[4:7]])
                elif tokens[0] == "f":
                    if len(tokens) < 4:
                        raise ValueError(f"{path}:{number}: a face needs at least 3 vertices "
                                         "(the file is truncated or malformed).")
                    # "i", "i/t", "i//n" or "i/t/n"; negative indices count from the end.
                    polygon = []
                    for token in tokens[1:]:
                        index = int(token.split("/", 1)[0])
                        if index == 0:
                            raise ValueError(f"{path}:{number}: face index 0 (OBJ indices "
                                             "start at 1, or count back from -1).")
                        if index < -len(vertices):
                            raise ValueError(
                                f"{path}:{number}: face index {index} counts back past the "
                                f"{len(vertices)} vertices before it (the file is corrupt).")
                        polygon.append(index - 1 if index > 0 else len(vertices) + index)
                    faces.extend(_fan(polygon))
            except ValueError as exc:
                if str(exc).startswith(str(path)):
                    raise
                raise _cut_short(path, number, line) from None
    values = {}
    if colours and len(colours) == len(vertices):
        values = dict(zip(("red", "green", "blue"), np.array(colours, dtype=np.float64).T))
    return vertices, faces, values


# The OFF header's prefixes this reader takes ("STCNOFF" and its parts): texture
# coordinates, colours and normals after each vertex's coordinates.
_OFF_HEADER = re.compile(r"(ST)?(C)?(N)?OFF")


def _read_off(path):
    with open(path, encoding="utf-8-sig", errors="replace") as stream:
        tokens, line_of = [], []  # the line of each token: a face ends with its line
        for number, line in enumerate(stream):
            words = line.split("#", 1)[0].split()
            tokens.extend(words)
            line_of.extend([number] * len(words))
    if not tokens or not tokens[0].endswith("OFF"):
        raise ValueError(f"{path}: not an OFF file (no OFF header).")
    header = _OFF_HEADER.fullmatch(tokens[0])
    if header is None:
        raise ValueError(f"{path}: unsupported OFF header {tokens[0]!r}; OFF, COFF, NOFF, "
                         "CNOFF and STOFF (3-D vertices) are supported.")
    try:
        n_vertices, n_faces = int(tokens[1]), int(tokens[2])
        int(tokens[3])
        if not line_of[1] == line_of[2] == line_of[3]:
            raise ValueError  # the counts are one line
    except (IndexError, ValueError):
        raise ValueError(f"{path}: malformed OFF file (the line after OFF must give the "
                         "numbers of vertices, faces and edges).") from None
    if n_vertices < 0 or n_faces < 0:
        raise ValueError(f"{path}: malformed OFF file (negative counts).")
    # A plain OFF file whose first vertex line holds more than its coordinates (a
    # colour, as in COFF) is read a vertex to a line; otherwise as a stream of
    # numbers, which may hold several vertices to a line. Where a plain file read a
    # vertex to a line comes out short, it is read as a stream.
    by_line = (header.group(0) != "OFF" or n_vertices > 0 and len(tokens) > 7
               and line_of[4] != line_of[1] and line_of[7] == line_of[4])
    try:
        return _off_body(path, header, tokens, line_of, n_vertices, n_faces, by_line)
    except ValueError as error:
        if not by_line or header.group(0) != "OFF":
            raise
        try:
            return _off_body(path, header, tokens, line_of, n_vertices, n_faces, False)
        except ValueError as stream_error:
            # The error of the reading that got through the vertices, the first's if both.
            if isinstance(stream_error, _OffFaceError) and not isinstance(
                    error, _OffFaceError):
                raise stream_error from None
            raise error from None


class _OffFaceError(ValueError):
    """A face of an OFF file that cannot be read, its vertices read."""


def _off_body(path, header, tokens, line_of, n_vertices, n_faces, by_line):
    """The vertices, faces and vertex values of an OFF file from its tokens after the
    counts, its vertices read a vertex to a line (``by_line``) or as a stream."""
    position = 4
    values = {}
    if not by_line:
        try:
            coordinates = np.array(tokens[position:position + 3 * n_vertices],
                                   dtype=np.float64)
        except ValueError:
            raise ValueError(f"{path}: malformed OFF file (a vertex coordinate is not a "
                             "number).") from None
        if coordinates.size != 3 * n_vertices:
            raise ValueError(
                f"{path}: truncated OFF file: its header declares {n_vertices} vertices, "
                f"the file holds {coordinates.size // 3}."
            )
        position += 3 * n_vertices
    else:
        # One vertex to a line, what follows its coordinates (a normal, a colour, even
        # in a plain OFF file) after them.
        coordinates, values, position = _off_vertex_lines(path, header, tokens, line_of,
                                                          n_vertices)
    faces = []
    for face in range(n_faces):
        try:
            count = int(tokens[position])
            polygon = [int(value) for value in tokens[position + 1:position + 1 + count]]
        except IndexError:
            polygon, count = [], 1
        except ValueError:
            raise _OffFaceError(f"{path}: malformed OFF file (face {face} is not a list "
                                "of vertex indices).") from None
        if len(polygon) != count:
            raise _OffFaceError(
                f"{path}: truncated OFF file: its header declares {n_faces} faces, the file "
                f"holds {face}."
            )
        if count < 3:
            raise _OffFaceError(
                f"{path}: malformed OFF file (face {face} has {count} vertices).")
        faces.extend(_fan(polygon))
        # What follows the indices on their line (a colour) is not read.
        last = line_of[position + count]
        position += 1 + count
        while position < len(tokens) and line_of[position] == last:
            position += 1
    return coordinates.reshape(n_vertices, 3), faces, values


def _off_vertex_lines(path, header, tokens, line_of, n_vertices):
    """The vertices of an OFF file one line each: coordinates, then the normal (N),
    the colour (C, 3 or 4 numbers) and texture coordinates (ST) of the header, and
    anything after what the header names (a colour in a plain OFF file), not read."""
    n_normal = 3 if header.group(3) else 0
    needed = 3 + n_normal + (3 if header.group(2) else 0)
    rows, position = [], 4
    for vertex in range(n_vertices):
        if position >= len(tokens):
            raise ValueError(f"{path}: truncated OFF file: its header declares {n_vertices} "
                             f"vertices, the file holds {vertex}.")
        stop = position
        while stop < len(tokens) and line_of[stop] == line_of[position]:
            stop += 1
        words = tokens[position:stop]
        try:
            numbers = [float(word) for word in words]
        except ValueError:
            numbers = []
        if len(numbers) < needed:
            raise ValueError(
                f"{path}:{line_of[position] + 1}: a {header.group(0)} vertex needs at least "
                f"{needed} numbers on its line, got {words!r} (the file is malformed).")
        rows.append(numbers[:needed])
        position = stop
    rows = np.array(rows, dtype=np.float64).reshape(n_vertices, needed)
    names = ["nx", "ny", "nz"][:n_normal] + (["red", "green", "blue"] if header.group(2) else [])
    values = {name: rows[:, 3 + column] for column, name in enumerate(names)}
    return rows[:, :3].ravel(), values, position


def _read_ply(path):
    return read_ply(path, _fan)


_READERS = {".obj": _read_obj, ".off": _read_off, ".ply": _read_ply}


def read_mesh(path):
    """Read one triangle mesh or point cloud, keeping the file's vertex order.

    OBJ, OFF and PLY (ASCII and binary) are read by small built-in parsers:
    polygons are split into fans of triangles, texture and normal indices are
    ignored, and vertices are never merged or split, so vertex ``i`` is
    vertex ``i`` of the file. A file with vertices and no faces is a point
    cloud (``faces`` of shape ``(0, 3)``). A PLY or OFF file cut short (its
    header declares more vertices or faces than it holds), a PLY file whose
    header is cut or missing, and a line of an OBJ file cut inside a vertex
    or a face raise a ``ValueError`` that says so. (An OBJ file holds no
    counts: one cut at the end of a line reads as a smaller mesh.)

    Parameters
    ----------
    path : str or path-like
        A ``.obj``, ``.off`` or ``.ply`` file.

    Returns
    -------
    mesh : tuple ``(vertices, faces)``
        Unpacks as the pair below, also available as ``mesh.vertices`` and
        ``mesh.faces``; ``mesh.values`` is a dict of the file's other
        per-vertex values, by name, each a float64 ``(n_vertices,)`` array:
        every vertex property of a PLY file but ``x``, ``y`` and ``z`` (the
        properties :func:`write_mesh` writes, colors as ``red``, ``green``,
        ``blue`` in ``[0, 255]``, normals, ...), the colors of an OBJ file's
        ``v x y z r g b`` lines as ``red``, ``green``, ``blue`` in ``[0, 1]``,
        the normals and colors of an NOFF, COFF or CNOFF file as ``nx``,
        ``ny``, ``nz`` and ``red``, ``green``, ``blue`` as written (alpha and
        texture coordinates are not read); empty if there are none.
    vertices : ndarray of shape (n_vertices, 3)
        Vertex coordinates (float64).
    faces : ndarray of shape (n_faces, 3)
        Triangle vertex indices (intp), checked to be in range.

    See Also
    --------
    write_mesh : Write meshes and point clouds with values per vertex.

    Examples
    --------
    >>> import os, tempfile
    >>> from skrpca import read_mesh
    >>> path = os.path.join(tempfile.mkdtemp(), "triangle.obj")
    >>> with open(path, "w") as f:
    ...     _ = f.write("v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n")
    >>> vertices, faces = read_mesh(path)
    >>> vertices.shape, faces.tolist()
    ((3, 3), [[0, 1, 2]])
    """
    path = Path(os.fspath(path))
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise ValueError(
            f"{path}: unsupported mesh format {path.suffix!r}; use .obj, .off or .ply."
        )
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a mesh file.")
    if not path.is_file():
        raise FileNotFoundError(f"no such mesh file: {path}")
    vertex_list, face_list, values = reader(path)
    vertices = np.asarray(vertex_list, dtype=np.float64).reshape(-1, 3)
    try:
        faces = np.asarray(face_list, dtype=np.intp).reshape(-1, 3)
    except OverflowError:
        raise ValueError(f"{path}: a face index is too large for any mesh (the file is "
                         "corrupt).") from None
    if len(vertices) == 0:
        raise ValueError(f"{path}: the file holds no vertices.")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(
            f"{path}: face indices must lie in [0, {len(vertices)}), got "
            f"[{faces.min()}, {faces.max()}] (the file is corrupt or its vertices cut short)."
        )
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"{path}: NaN or infinite vertex coordinates.")
    return MeshData(vertices, faces, values)


def _triangle_set(faces):
    """The faces as a sorted array of sorted vertex triples (order and winding ignored)."""
    triples = np.sort(faces, axis=1)
    return triples[np.lexsort(triples.T[::-1])]


def read_meshes(paths):
    """Read one surface in several poses from mesh files with one connectivity.

    Every file must have the same number of vertices and the same triangles
    (as sets of vertex indices: the order of the faces and their winding may
    differ). The faces of the first file are returned for all.

    Parameters
    ----------
    paths : sequence of str or path-like
        Mesh files (``.obj``, ``.off`` or ``.ply``; see :func:`read_mesh`),
        at least one.

    Returns
    -------
    data : :class:`~sklearn.utils.Bunch`
        With ``vertices`` (n_poses, n_vertices, 3), ``faces`` (n_faces, 3),
        ``names`` (the file names without extension) and ``filenames``.

    Examples
    --------
    >>> import os, tempfile
    >>> from skrpca import read_meshes
    >>> folder = tempfile.mkdtemp()
    >>> for name, z in [("flat", 0), ("bent", 1)]:
    ...     with open(os.path.join(folder, name + ".obj"), "w") as f:
    ...         _ = f.write(f"v 0 0 0\\nv 1 0 0\\nv 0 1 {z}\\nf 1 2 3\\n")
    >>> data = read_meshes([os.path.join(folder, n + ".obj") for n in ("flat", "bent")])
    >>> data.vertices.shape, data.names.tolist()
    ((2, 3, 3), ['flat', 'bent'])
    """
    if isinstance(paths, (str, os.PathLike)):
        raise TypeError("paths must be a sequence of file names, got a single path.")
    paths = [Path(os.fspath(path)) for path in paths]
    if not paths:
        raise ValueError("paths is empty; give at least one mesh file.")
    poses = []
    first_faces = first_set = None
    for path in paths:
        vertices, faces = read_mesh(path)
        if first_faces is None:
            first_faces, first_set = faces, _triangle_set(faces)
        elif len(vertices) != len(poses[0]):
            raise ValueError(
                f"{path} has {len(vertices)} vertices but {paths[0]} has {len(poses[0])}: "
                "the meshes must share one connectivity."
            )
        elif faces.shape != first_faces.shape or not np.array_equal(
            _triangle_set(faces), first_set
        ):
            raise ValueError(
                f"{path} has other triangles than {paths[0]}: the meshes must share one "
                "connectivity (vertex i the same point in every pose, the same faces)."
            )
        poses.append(vertices)
    names = np.array([path.stem for path in paths])
    return Bunch(
        vertices=np.stack(poses),
        faces=first_faces,
        names=names,
        filenames=np.array([str(path) for path in paths]),
    )
