"""The whole problem of a fit on top of any solver: the kept constants, the
``mu = 0`` limit, and which solver ``"auto"`` stands for."""

import numpy as np

from .._operators import one_blas_pool, prefers_dense


def choose_solver(n_features, n_components, solver):
    """The solver ``"auto"`` stands for, from the problem's shape alone."""
    if solver != "auto":
        return solver
    if prefers_dense(n_features, n_components):
        return "dense"
    return "lanczos"


def _orthonormal_columns(matrix, rtol=1e-10):
    """Orthonormal basis of the column span of ``matrix`` (numerically nonzero part)."""
    if matrix.shape[1] == 0:
        return matrix
    U, singular, _ = np.linalg.svd(matrix, full_matrices=False)
    if singular.size == 0 or singular[0] == 0:
        return U[:, :0]
    return U[:, singular > rtol * max(1.0, singular[0])]


def solve_problem(laplacian, G, t, n_wanted, *, mu_zero, keep_constants, eig, label,
                  orthogonal=False):
    """The leading ``n_wanted`` components of a fit, in the symmetric frame.

    Places the forced functions first (the constants for ``keep_constants``;
    at ``mu = 0`` the data span) and asks ``eig(G, t, n, forced)`` for the
    rest: a callable returning ``(values, vectors, label)``, the vectors an
    array or an :class:`InBasis`. ``orthogonal`` says that the columns of
    ``G`` are orthogonal and in descending norm (a factor from an
    eigendecomposition of ``G G^T``): at ``mu = 0`` they are their own SVD.

    Returns
    -------
    values : ndarray of shape (n_wanted,)
    parts : list of ndarray and InBasis
        The orthonormal components, in order, column blocks of
        ``(n_vertices, n_wanted)`` in all (see :func:`stack`).
    solver : str
        The label of the solver that ran (``"svd"`` and ``"svd+..."`` at
        ``mu = 0``).
    """
    # The pools sized for the whole problem; ARPACK's iteration runs in scipy's.
    with one_blas_pool("scipy" if label == "arpack" else "numpy"):
        return _solve_problem(laplacian, G, t, n_wanted, mu_zero=mu_zero,
                              keep_constants=keep_constants, eig=eig, label=label,
                              orthogonal=orthogonal)


def _solve_problem(laplacian, G, t, n_wanted, *, mu_zero, keep_constants, eig, label,
                   orthogonal=False):
    null = laplacian._null_basis()
    n_vertices = laplacian.n_vertices
    if not mu_zero:
        if not keep_constants:
            values, vectors, used = eig(G, t, n_wanted, None)
            return values, [vectors], used
        # The limit of the proper prior (W + eps A)^-1 as eps -> 0: the constants come
        # first, as the leading eigenvectors of the covariance within their span.
        n_const = min(null.shape[1], n_wanted)
        NG = null.T @ G
        kept_values, rotation = np.linalg.eigh(NG @ NG.T)
        kept_values = kept_values[::-1][:n_const]
        # Of rows with no part along the constants (sharing one level), the product
        # null^T G leaves rounding alone: a level below it is none, which whitening
        # leaves unscaled instead of dividing by its root.
        rounding = max(G.shape) * np.finfo(float).eps * np.linalg.norm(G)
        kept_values[kept_values <= rounding**2] = 0.0
        kept = null @ rotation[:, ::-1][:, :n_const]
        if n_wanted == n_const:
            return kept_values, [kept], label
        values, vectors, used = eig(G, t, n_wanted - n_const, null)
        return np.concatenate([kept_values, values]), [kept, vectors], used

    # mu = 0: A-weighted PCA from the thin SVD of G, then the mu -> 0+ limit.
    if orthogonal:
        # A factor of orthogonal columns in descending norm: its own thin SVD.
        singular = np.linalg.norm(G, axis=0)
        U = G / np.where(singular > 0, singular, 1.0)
    else:
        U, singular, _ = np.linalg.svd(G, full_matrices=False)
    rank = int(np.sum(singular > singular[0] * max(G.shape) * np.finfo(float).eps)) if (
        singular.size and singular[0] > 0) else 0
    n_data = min(rank, n_wanted)
    values, vectors = singular[:n_data] ** 2, U[:, :n_data]
    n_rest = n_wanted - n_data
    if n_rest == 0:
        return values, [vectors], "svd"
    data_span = U[:, :rank]
    forced = data_span
    extra = np.zeros((n_vertices, 0))
    if keep_constants:
        remainder = _orthonormal_columns(null - data_span @ (data_span.T @ null))
        extra = remainder[:, :n_rest]
        forced = np.hstack([data_span, remainder])
    n_prior = n_rest - extra.shape[1]
    parts, used = [vectors, extra], "svd"
    if n_prior:
        t_prior = 1.0 if laplacian._lambda_1() is not None else 0.0
        _, prior, completion = eig(None, t_prior, n_prior, forced)
        parts.append(prior)
        used = f"svd+{completion}"
    return np.concatenate([values, np.zeros(n_rest)]), parts, used
