"""Input checks for operators and geometry.

Every public entry point validates here, before any compiled code (LAPACK,
ARPACK, a sparse factorization, a KD-tree) sees its input, so that bad input
raises a ``TypeError`` or ``ValueError`` that names the argument and what was
expected.
"""

import numbers
import sys
import warnings

import numpy as np
import scipy.sparse as sp

__all__ = [
    "warn_at_caller",
    "check_stiffness",
    "check_mass",
    "check_int",
    "check_vertices_faces",
    "check_points",
]

# Relative tolerances of the operator checks. A stiffness matrix assembled in
# double precision is symmetric and has zero row sums to rounding; float32
# input (or a matrix assembled in single precision) needs the looser bound.
_SYMMETRY_RTOL = 1e-6
_ROW_SUM_RTOL = 1e-6


_PACKAGE = __name__.split(".")[0]

# scikit-learn's wrappers of an estimator's own methods (fit's context, set_output's
# transform), which stand between a user's call and the package.
_WRAPPERS = ("sklearn.base", "sklearn.utils._set_output")


def _in_package(frame):
    name = frame.f_globals.get("__name__", "")
    return name == _PACKAGE or name.startswith(_PACKAGE + ".") or name in _WRAPPERS


def warn_at_caller(message, category=UserWarning):
    """``warnings.warn`` attributed to the first frame outside this package and
    scikit-learn's wrappers of its methods (by module name): the user's call,
    through whichever of the package's methods and wrappers (the blocks of a
    memory map, a search's chosen model, ``fit``'s context) it passed."""
    frame, level = sys._getframe(1), 2
    while frame is not None and _in_package(frame):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)


def check_int(value, name, *, minimum=None, maximum=None):
    """Return ``value`` as a Python int, or raise naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}: {value!r}.")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}.")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}.")
    return value


def _as_float_array(value, name):
    """Convert to a float64 ndarray, raising TypeError for non-numeric input."""
    if sp.issparse(value):
        raise TypeError(f"{name} must be a dense array, got a sparse matrix.")
    try:
        array = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise TypeError(f"{name} must be array-like of numbers: {exc}") from None
    if array.dtype == object or not (
        np.issubdtype(array.dtype, np.number) or array.dtype == bool
    ):
        raise TypeError(f"{name} must hold real numbers, got dtype {array.dtype}.")
    if np.iscomplexobj(array):
        raise TypeError(f"{name} must be real, got complex dtype {array.dtype}.")
    return array.astype(np.float64, copy=False)


def check_stiffness(stiffness):
    """Validate a stiffness matrix and return it as float64 CSR.

    Checks: a square 2-D matrix (sparse or dense) of finite real numbers,
    symmetric, with a nonnegative diagonal and zero row sums (so the constant
    functions are in its null space). Explicit zeros are removed, so the
    sparsity pattern is the graph of the operator.
    """
    if sp.issparse(stiffness):
        # The matrix's dtype, not its data's (an object array of rows for LIL).
        if stiffness.dtype.kind == "c":
            raise TypeError("stiffness must be real, got a complex sparse matrix.")
        matrix = sp.csr_matrix(stiffness, dtype=np.float64, copy=True)
    else:
        array = _as_float_array(stiffness, "stiffness")
        if array.ndim != 2:
            raise ValueError(
                f"stiffness must be a 2-D (n_vertices, n_vertices) matrix, got {array.ndim}-D "
                f"with shape {array.shape}."
            )
        matrix = sp.csr_matrix(array)
    n_rows, n_cols = matrix.shape
    if n_rows != n_cols:
        raise ValueError(f"stiffness must be square, got shape {matrix.shape}.")
    if n_rows == 0:
        raise ValueError("stiffness must have at least one row, got shape (0, 0).")
    matrix.sum_duplicates()
    if not np.all(np.isfinite(matrix.data)):
        raise ValueError("stiffness has NaN or infinite entries; expected finite values.")
    matrix.eliminate_zeros()
    matrix.sort_indices()
    scale = np.abs(matrix.data).max() if matrix.nnz else 0.0
    if scale > 0:
        asymmetry = abs(matrix - matrix.T)
        worst = asymmetry.data.max() if asymmetry.nnz else 0.0
        if worst > _SYMMETRY_RTOL * scale:
            raise ValueError(
                f"stiffness must be symmetric: max |W - W.T| = {worst:.3g} exceeds "
                f"{_SYMMETRY_RTOL:g} x max |W| = {scale:.3g}."
            )
        # Symmetrize exactly, so that every later computation sees a symmetric W.
        matrix = ((matrix + matrix.T) * 0.5).tocsr()
        matrix.sort_indices()
    diagonal = matrix.diagonal()
    if np.any(diagonal < 0):
        i = int(np.flatnonzero(diagonal < 0)[0])
        raise ValueError(
            f"stiffness must be positive semidefinite with a nonnegative diagonal "
            f"(the PSD sign convention: -L for libigl's cotmatrix); W[{i}, {i}] = "
            f"{diagonal[i]:.3g} < 0."
        )
    row_sums = np.asarray(matrix.sum(axis=1)).ravel()
    row_abs = np.asarray(abs(matrix).sum(axis=1)).ravel()
    bad = np.abs(row_sums) > _ROW_SUM_RTOL * row_abs + 1e-300
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"stiffness rows must sum to zero (constant functions in the null space); row {i} "
            f"sums to {row_sums[i]:.3g} against a row magnitude of {row_abs[i]:.3g}."
        )
    return matrix


def check_mass(mass, n_vertices):
    """Validate a lumped mass and return it as a float64 (n_vertices,) array.

    Accepts a 1-D array, or a diagonal 2-D matrix (sparse or dense, as libigl's
    ``massmatrix`` returns), whose diagonal is taken.
    """
    if sp.issparse(mass) and mass.dtype.kind == "c":
        raise TypeError("mass must be real, got a complex sparse matrix.")
    if sp.issparse(mass) or (hasattr(mass, "ndim") and getattr(mass, "ndim", 1) == 2):
        matrix = sp.csr_matrix(mass) if sp.issparse(mass) else sp.csr_matrix(
            _as_float_array(mass, "mass")
        )
        if matrix.shape != (n_vertices, n_vertices):
            raise ValueError(
                f"mass given as a matrix must have shape ({n_vertices}, {n_vertices}) to match "
                f"stiffness, got {matrix.shape}."
            )
        off_diagonal = matrix - sp.diags(matrix.diagonal())
        off_diagonal.eliminate_zeros()
        if off_diagonal.nnz:
            raise ValueError(
                "mass must be a lumped (diagonal) mass; the matrix given has "
                f"{off_diagonal.nnz} off-diagonal nonzeros."
            )
        mass = np.asarray(matrix.diagonal(), dtype=np.float64)
    array = _as_float_array(mass, "mass")
    if array.ndim != 1:
        raise ValueError(
            f"mass must be a 1-D array of shape ({n_vertices},), got shape {array.shape}."
        )
    if array.shape[0] != n_vertices:
        raise ValueError(
            f"mass must have one entry per vertex: stiffness is {n_vertices} x {n_vertices} "
            f"but mass has {array.shape[0]} entries."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError("mass has NaN or infinite entries; expected finite positive values.")
    if np.any(array <= 0):
        i = int(np.flatnonzero(array <= 0)[0])
        raise ValueError(
            f"mass must be strictly positive (an area per vertex); mass[{i}] = {array[i]:.3g}. "
            "A vertex with no area is usually unreferenced by any face."
        )
    return np.array(array, dtype=np.float64, copy=True)


# --- geometry -----------------------------------------------------------------


def _check_positions(positions, name, item, count, widths):
    """A finite float64 (count, width) array of positions, or raise naming ``name``."""
    array = _as_float_array(positions, name)
    if array.ndim != 2 or array.shape[1] not in widths:
        raise ValueError(
            f"{name} must be a 2-D ({count}, 3) array of {item} positions, got shape "
            f"{array.shape}."
        )
    if array.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one {item}, got shape {array.shape}.")
    if not np.all(np.isfinite(array)):
        row = int(np.flatnonzero(~np.all(np.isfinite(array), axis=1))[0])
        raise ValueError(f"{name} has NaN or infinite coordinates (first at {item} {row}).")
    return array


def check_vertices_faces(V, F):
    """Validate a triangle mesh and return ``(V, F)`` as float64 and intp arrays.

    Checks: ``V`` is a finite real (n_vertices, 3) array (an (n_vertices, 2)
    planar array is taken as ``z = 0``); ``F`` is an integer (n_faces, 3)
    array with at least one face whose indices lie in ``[0, n_vertices)``.
    The index range is checked here, before any compiled code sees ``F``.
    Vertices used by no face are allowed (the builders decide what they get).
    """
    V = _check_positions(V, "V", "vertex", "n_vertices", widths=(2, 3))
    if V.shape[1] == 2:
        V = np.column_stack([V, np.zeros(len(V))])
    V = np.ascontiguousarray(V)

    if sp.issparse(F):
        raise TypeError("F must be a dense integer array, got a sparse matrix.")
    F = np.asarray(F)
    if F.dtype == bool or not np.issubdtype(F.dtype, np.integer):
        raise TypeError(
            f"F must be an integer array of vertex indices, got dtype {F.dtype}; "
            "convert it with F.astype(int) if it holds whole numbers."
        )
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(
            f"F must be a 2-D (n_faces, 3) array of triangle vertex indices, got shape "
            f"{F.shape}; split polygons into triangles first."
        )
    if F.shape[0] == 0:
        raise ValueError("F must have at least one face, got shape (0, 3); for a point cloud "
                         "(no faces) use knn_laplacian.")
    n_vertices = V.shape[0]
    low, high = F.min(), F.max()
    if low < 0 or high >= n_vertices:
        bad = low if low < 0 else high
        raise ValueError(
            f"F has vertex index {bad} outside [0, {n_vertices}): face indices must refer to "
            f"rows of V, which has {n_vertices} vertices."
        )
    F = np.ascontiguousarray(F, dtype=np.intp)
    return V, F


def check_points(P):
    """Validate a point cloud and return it as a float64 (n_points, 3) array.

    Checks: a 2-D (n_points, 3) array of finite real numbers with at least
    one point.
    """
    P = _check_positions(P, "points", "point", "n_points", widths=(3,))
    return np.ascontiguousarray(P)


def check_point_poses(P):
    """Validate one or several poses of a point cloud; return a (n_poses, n_points, 3) array.

    Checks: a 2-D (n_points, 3) array (one pose) or a 3-D (n_poses, n_points,
    3) array with at least one pose and one point, of finite real numbers;
    planar points, ``(..., 2)``, are taken as ``z = 0``.
    """
    if isinstance(P, (list, tuple)) and P and all(np.ndim(pose) == 2 for pose in P):
        counts = sorted({np.shape(pose)[0] for pose in P})
        if len(counts) > 1:
            raise ValueError(
                "the poses of points must be the same points in the same order, got poses "
                f"of {', '.join(map(str, counts))} points."
            )
    array = _as_float_array(P, "points")
    if array.ndim in (2, 3) and array.shape[-1] == 2:  # planar points, as z = 0
        array = np.concatenate([array, np.zeros(array.shape[:-1] + (1,))], axis=-1)
    if array.ndim == 2:
        return check_points(array)[np.newaxis]
    if array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(
            "points must be a 2-D (n_points, 3) array of point positions or a 3-D "
            f"(n_poses, n_points, 3) array of several poses of them, got shape {array.shape}."
        )
    if array.shape[0] == 0:
        raise ValueError(f"points must hold at least one pose, got shape {array.shape}.")
    if array.shape[1] == 0:
        raise ValueError(f"points must hold at least one point, got shape {array.shape}.")
    finite = np.all(np.isfinite(array), axis=2)
    if not np.all(finite):
        pose, row = (int(a[0]) for a in np.nonzero(~finite))
        raise ValueError(
            f"points has NaN or infinite coordinates (first at point {row} of pose {pose})."
        )
    return np.ascontiguousarray(array)
