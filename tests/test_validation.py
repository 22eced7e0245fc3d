"""Tests of the input checks in ``skrpca._validation``."""

import numpy as np
import pytest
import scipy.sparse as sp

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


def test_check_vertices_faces_rejects_unused_vertices():
    V = np.vstack([TRIANGLE_V, [[5.0, 5, 5], [6, 6, 6]]])
    with pytest.raises(
        ValueError, match=r"2 of the 5 vertices are used by no face \(first: vertex 3\)"
    ):
        check_vertices_faces(V, TRIANGLE_F)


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
