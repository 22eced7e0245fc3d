"""Tests of the input checks in ``skrpca._validation``."""

import numpy as np
import pytest
import scipy.sparse as sp

from skrpca import _validation
from skrpca._validation import check_points, check_vertices_faces

# --- check_vertices_faces -------------------------------------------------------

TRIANGLE_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
TRIANGLE_F = np.array([[0, 1, 2]])


def test_check_vertices_faces_returns_float64_and_intp():
    V, F = check_vertices_faces(TRIANGLE_V.astype(np.float32), TRIANGLE_F.astype(np.uint8))
    assert V.dtype == np.float64 and F.dtype == np.intp
    assert V.flags.c_contiguous and F.flags.c_contiguous
    np.testing.assert_array_equal(V, TRIANGLE_V)
    np.testing.assert_array_equal(F, TRIANGLE_F)


def test_check_vertices_faces_pads_planar_vertices():
    V, _ = check_vertices_faces(TRIANGLE_V[:, :2], TRIANGLE_F)
    np.testing.assert_array_equal(V, TRIANGLE_V)


@pytest.mark.parametrize(
    "V, error, match",
    [
        ([["a", "b", "c"]] * 3, TypeError, "V must hold real numbers"),
        (
            np.zeros((3, 4)),
            ValueError,
            r"V must be a 2-D \(n_vertices, 3\) array .* shape \(3, 4\)",
        ),
        (np.zeros(9), ValueError, r"V must be a 2-D \(n_vertices, 3\) array .* shape \(9,\)"),
        (np.zeros((0, 3)), ValueError, "V must hold at least one vertex"),
        (
            np.array([[0.0, 0, 0], [1, np.inf, 0], [0, 1, 0]]),
            ValueError,
            r"V has NaN or infinite coordinates \(first at vertex 1\)",
        ),
    ],
)
def test_check_vertices_faces_rejects_bad_vertices(V, error, match):
    with pytest.raises(error, match=match):
        check_vertices_faces(V, TRIANGLE_F)


@pytest.mark.parametrize(
    "F, error, match",
    [
        (sp.csr_matrix(TRIANGLE_F), TypeError, "F must be a dense integer array"),
        (TRIANGLE_F.astype(float), TypeError, r"F must be an integer array .* dtype float64"),
        (TRIANGLE_F.astype(bool), TypeError, "F must be an integer array .* dtype bool"),
        (np.array([[0, 1, 2, 0]]), ValueError, r"F must be a 2-D \(n_faces, 3\) array .* \(1, 4\)"),
        (np.array([0, 1, 2]), ValueError, r"F must be a 2-D \(n_faces, 3\) array"),
        (np.zeros((0, 3), dtype=int), ValueError, "F must have at least one face"),
        (np.array([[0, 1, -1]]), ValueError, r"F has vertex index -1 outside \[0, 3\)"),
        (np.array([[0, 1, 3]]), ValueError, r"F has vertex index 3 outside \[0, 3\)"),
        (np.array([[0, 1, 2**40]]), ValueError, r"F has vertex index 1099511627776 outside"),
    ],
)
def test_check_vertices_faces_rejects_bad_faces(F, error, match):
    with pytest.raises(error, match=match):
        check_vertices_faces(TRIANGLE_V, F)


def test_check_vertices_faces_accepts_unused_vertices():
    V = np.vstack([TRIANGLE_V, [[5.0, 5, 5], [6, 6, 6]]])
    checked_V, checked_F = check_vertices_faces(V, TRIANGLE_F)
    np.testing.assert_array_equal(checked_V, V)
    np.testing.assert_array_equal(checked_F, TRIANGLE_F)


def test_check_vertices_faces_does_not_modify_its_input():
    V, F = TRIANGLE_V[:, :2].astype(np.float32), TRIANGLE_F.astype(np.int32)
    V_copy, F_copy = V.copy(), F.copy()
    checked_V, checked_F = check_vertices_faces(V, F)
    checked_V[0, 0], checked_F[0, 0] = 9.0, 2
    np.testing.assert_array_equal(V, V_copy)
    np.testing.assert_array_equal(F, F_copy)


# --- check_points ---------------------------------------------------------------


def test_check_points_returns_contiguous_float64():
    P = np.asfortranarray(np.arange(12, dtype=np.int32).reshape(4, 3))
    checked = check_points(P)
    assert checked.dtype == np.float64 and checked.flags.c_contiguous
    np.testing.assert_array_equal(checked, P)


@pytest.mark.parametrize(
    "P, error, match",
    [
        (np.zeros((4, 3), dtype=complex), TypeError, "points must be real"),
        (np.zeros((4, 2)), ValueError, r"points must be a 2-D \(n_points, 3\) array .* \(4, 2\)"),
        (np.zeros((0, 3)), ValueError, "points must hold at least one point"),
        (
            np.array([[0.0, 0, 0], [0, 0, np.nan]]),
            ValueError,
            r"points has NaN or infinite coordinates \(first at point 1\)",
        ),
    ],
)
def test_check_points_rejects_bad_points(P, error, match):
    with pytest.raises(error, match=match):
        check_points(P)


# --- check_stiffness, check_mass, check_int ------------------------------------------
from skrpca._validation import check_int, check_mass, check_stiffness  # noqa: E402

CHAIN = np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])


def test_check_stiffness_returns_symmetric_csr_without_explicit_zeros():
    W = sp.coo_matrix(CHAIN)
    W = sp.coo_matrix((np.append(W.data, 0.0), (np.append(W.row, 0), np.append(W.col, 2))),
                      shape=(3, 3))
    checked = check_stiffness(W)
    assert sp.isspmatrix_csr(checked) and checked.dtype == np.float64
    assert checked.nnz == 7
    np.testing.assert_array_equal(checked.toarray(), CHAIN)
    np.testing.assert_array_equal(check_stiffness(CHAIN.tolist()).toarray(), CHAIN)


@pytest.mark.parametrize(
    "W, error, match",
    [
        ("abc", TypeError, "stiffness must hold real numbers"),
        (CHAIN.astype(complex), TypeError, "stiffness must be real"),
        (sp.csr_matrix(CHAIN.astype(complex)), TypeError, "stiffness must be real"),
        (sp.lil_matrix(CHAIN.astype(complex)), TypeError, "stiffness must be real"),
        (np.ones(3), ValueError, r"stiffness must be a 2-D \(n_vertices, n_vertices\) matrix"),
        (np.zeros((2, 3)), ValueError, r"stiffness must be square, got shape \(2, 3\)"),
        (np.zeros((0, 0)), ValueError, "at least one row"),
        (np.where(CHAIN == 2.0, np.nan, CHAIN), ValueError, "NaN or infinite"),
        (CHAIN + np.triu(np.ones((3, 3)), 1) * 0.5, ValueError, "stiffness must be symmetric"),
        (-CHAIN, ValueError, r"nonnegative diagonal .*cotmatrix.*W\[0, 0\]"),
        (CHAIN + np.eye(3), ValueError, "rows must sum to zero.*row 0 sums to 1"),
    ],
)
def test_check_stiffness_rejects(W, error, match):
    with pytest.raises(error, match=match):
        check_stiffness(W)


def test_check_mass_accepts_a_vector_or_a_diagonal_matrix():
    np.testing.assert_array_equal(check_mass([1, 2, 3], 3), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(check_mass(sp.diags([1.0, 2.0, 3.0]), 3), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(check_mass(np.diag([1.0, 2.0, 3.0]), 3), [1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    "mass, error, match",
    [
        (["a", "b", "c"], TypeError, "mass must hold real numbers"),
        (np.ones((3, 1)), ValueError, r"must have shape \(3, 3\) to match stiffness"),
        (np.ones((3, 3)), ValueError, "lumped \\(diagonal\\) mass.*6 off-diagonal"),
        (np.ones(4), ValueError, "stiffness is 3 x 3 but mass has 4 entries"),
        ([1.0, np.nan, 1.0], ValueError, "mass has NaN or infinite"),
        ([1.0, 0.0, 1.0], ValueError, r"strictly positive .*mass\[1\] = 0"),
        ([1.0, -2.0, 1.0], ValueError, r"mass\[1\] = -2"),
        (sp.diags([1.0, 1.0 + 1j, 1.0]), TypeError, "mass must be real"),
    ],
)
def test_check_mass_rejects(mass, error, match):
    with pytest.raises(error, match=match):
        check_mass(mass, 3)


def test_check_mass_rejects_a_sparse_vector_shape():
    with pytest.raises(ValueError, match=r"must have shape \(3, 3\)"):
        check_mass(sp.csr_matrix(np.ones((1, 3))), 3)


@pytest.mark.parametrize(
    "value, kwargs, error, match",
    [
        (2.5, {}, TypeError, "k must be an integer, got float"),
        (True, {}, TypeError, "k must be an integer, got bool"),
        (0, {"minimum": 1}, ValueError, "k must be >= 1, got 0"),
        (11, {"maximum": 10}, ValueError, "k must be <= 10, got 11"),
    ],
)
def test_check_int_rejects(value, kwargs, error, match):
    with pytest.raises(error, match=match):
        check_int(value, "k", **kwargs)
    assert check_int(np.int64(5), "k") == 5


def test_dense_arrays_reject_sparse_and_ragged_input():
    with pytest.raises(TypeError, match="points must be a dense array, got a sparse matrix"):
        check_points(sp.csr_matrix(np.ones((4, 3))))
    with pytest.raises(TypeError, match="mass must be array-like of numbers"):
        check_mass([[1.0], [1.0, 2.0], 3.0], 3)


def test_check_mass_rejects_arrays_of_three_dimensions():
    with pytest.raises(ValueError, match=r"mass must be a 1-D array of shape \(3,\)"):
        check_mass(np.ones((1, 1, 3)), 3)


def test_warnings_name_the_callers_line_past_the_package_and_sklearns_wrappers():
    # A frame of scikit-learn's wrapper of fit (or of the package) between the
    # caller and the warning is passed over: the warning names the caller's line.
    for module in ("sklearn.base", "sklearn.utils._set_output", "skrpca._estimator"):
        wrapper = {"__name__": module, "warn": _validation.warn_at_caller}
        exec("def call():\n    warn('from inside')\n", wrapper)
        with pytest.warns(UserWarning, match="from inside") as record:
            wrapper["call"]()
        assert record[0].filename == __file__
    # A module whose name only begins like the package's is the caller's.
    user = {"__name__": "skrpca_tools", "warn": _validation.warn_at_caller}
    exec("def call():\n    warn('from a user module')\n", user)
    with pytest.warns(UserWarning, match="from a user module") as record:
        user["call"]()
    assert record[0].filename == "<string>"
