"""Implicitly restarted Lanczos (ARPACK) on the matrix-free operator."""

import numpy as np
from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh
from sklearn.utils import check_random_state

from .._operators import ConvergenceError, one_blas_pool, project_out, regularized_operator
from ._blocks import LANCZOS_BLOCK
from .dense import _descending
from .lanczos import _missed_pair


def solve_arpack(laplacian, G, t, n_components, forced=None, *, tol=0.0, v0=None,
                 random_state=None, verbose=0):
    """Leading eigenpairs by implicitly restarted Lanczos (ARPACK).

    The operator is applied matrix-free: one solve with the pinned
    factorization and two thin products per iteration. Same parameters and
    returns as :func:`solve_dense`, plus ARPACK's tolerance ``tol`` (0 means
    machine precision), start vector ``v0``, and ``verbose`` (2 prints the
    number of operator applications).

    One start vector reaches only one direction of an eigenvalue's
    eigenspace but for rounding: of a repeated eigenvalue (a symmetric
    shape) ARPACK may return fewer copies than there are, and at a loose
    ``tol`` it may pass over a pair and return the next. The result is
    checked as block Lanczos checks its own (:func:`.lanczos._missed_pair`,
    a few block Lanczos steps beside the pairs found, from
    ``random_state``).

    Raises
    ------
    ConvergenceError
        If ARPACK does not converge, or the check finds a pair it missed.
    """
    n_vertices = laplacian.n_vertices
    n_forced = 0 if forced is None else forced.shape[1]
    if n_components >= n_vertices - n_forced:
        raise ValueError(
            f"solver='arpack' needs n_components < {n_vertices - n_forced} (the dimension of "
            f"the problem), got {n_components}; use solver='dense'."
        )
    if t == 0 and (G is None or not np.any(G)):
        # The zero operator (no data and no prior: W = 0): every function beside the
        # forced ones is an eigenfunction of eigenvalue 0, and ARPACK's Krylov space
        # of it is empty. Orthonormal ones, from a fixed seed.
        rng = np.random.default_rng(0)
        Z = project_out(forced, rng.standard_normal((n_vertices, n_components)))
        Q = np.linalg.qr(project_out(forced, Z))[0]
        return np.zeros(n_components), Q
    if t > 0:
        laplacian._factor()  # factor before the iteration starts
    op = regularized_operator(laplacian, G, t, forced)
    applications = [0]
    if verbose >= 2:
        inner = op

        def counted(v):
            applications[0] += 1 if v.ndim == 1 else v.shape[1]
            return inner @ v

        op = LinearOperator(inner.shape, matvec=counted, matmat=counted, dtype=np.float64)
    if v0 is not None:
        v0 = project_out(forced, v0[:, None])[:, 0]
    ncv = min(n_vertices - n_forced, max(2 * n_components + 1, 20))
    try:
        with one_blas_pool("scipy"):
            values, vectors = eigsh(op, k=n_components, which="LA", v0=v0, tol=tol, ncv=ncv)
    except ArpackNoConvergence as exc:
        raise ConvergenceError(
            f"ARPACK did not converge for {n_components} eigenpairs"
            + (f" beside the {n_forced} fixed functions" if n_forced else "")
            + f" ({len(exc.eigenvalues)} converged); raise tol or use solver='dense'."
        ) from exc
    if verbose >= 2:
        print(f"[ARPACK] {n_components} pairs, ncv={ncv}: {applications[0]} operator "
              f"applications", flush=True)
    values, vectors = _descending(values, project_out(forced, vectors))
    if n_components > 1 and _missed_pair(
            laplacian, G, t, forced, values, vectors, LANCZOS_BLOCK,
            check_random_state(random_state), verbose, label="ARPACK"):
        raise ConvergenceError(
            f"ARPACK missed one of the {n_components} leading pairs: a copy of a "
            "repeated eigenvalue (a symmetric shape has them), or a pair a loose tol "
            f"(tol={tol:g}) let it pass over; use solver='lanczos', whose blocks find "
            "them, solver='dense', or a smaller tol.")
    return values, vectors
