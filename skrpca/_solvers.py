"""Eigen solvers for the regularized PCA problem.

Everything here works in the symmetric frame of :mod:`skrpca._operators`:
the leading eigenpairs of ``M = Pi (G G^T + t L^+) Pi``, where
``Pi = I - F F^T`` removes the span of an optional *forced* set of
orthonormal columns ``F`` (the constants, or the data span at ``mu = 0``),
restricted to ``range(Pi)``. The functions are pure: they read the
operator-only caches of the :class:`~skrpca.Laplacian` (its factorization
and null basis) and keep nothing.

- :func:`solve_dense`: a dense symmetric eigendecomposition (small problems).
- :func:`solve_arpack`: implicitly restarted Lanczos on the matrix-free
  operator.
- :class:`KrylovBasis`: Rayleigh-Ritz in one block Krylov space
  ``span{S, L^+ S, (L^+)^2 S, ...}`` that serves every ``t`` and every data
  set ``G`` inside ``span S`` at once (the folds of a cross-validation and
  the refit), each answer checked by a bound on its true residual.
- :func:`solve_problem`: the whole problem of a fit (kept constants, the
  ``mu = 0`` limit) on top of any of them.
"""

import time

import numpy as np
import scipy.linalg
from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh

from ._operators import (
    ConvergenceError,
    apply_pinv,
    apply_pinv_into,
    dense_pinv,
    one_blas_pool,
    prefers_dense,
    project_out,
    regularized_operator,
    remove_span,
)

__all__ = [
    "ConvergenceError",
    "InBasis",
    "KrylovBasis",
    "RowSelection",
    "choose_solver",
    "solve_arpack",
    "solve_dense",
    "solve_lanczos",
    "solve_problem",
]


def choose_solver(n_features, n_components, solver):
    """The solver ``"auto"`` stands for, from the problem's shape alone."""
    if solver != "auto":
        return solver
    if prefers_dense(n_features, n_components):
        return "dense"
    return "lanczos"


def _descending(values, vectors):
    order = np.argsort(values)[::-1]
    return values[order], vectors[:, order]


def solve_dense(laplacian, G, t, n_components, forced=None):
    """Leading eigenpairs by a dense symmetric eigendecomposition.

    Parameters
    ----------
    laplacian : Laplacian
    G : ndarray of shape (n_vertices, k) or None
        Data factor, ``G G^T = A^(1/2) C A^(1/2)``.
    t : float
        Weight of the prior ``L^+`` (``mu * prior_scale``); 0 drops it.
    n_components : int
        Number of eigenpairs wanted.
    forced : ndarray of shape (n_vertices, f) or None
        Orthonormal columns whose span is excluded.

    Returns
    -------
    values : ndarray of shape (n_components,), descending
    vectors : ndarray of shape (n_vertices, n_components), orthonormal
    """
    n_vertices = laplacian.n_vertices
    matrix = t * dense_pinv(laplacian) if t > 0 else np.zeros((n_vertices, n_vertices))
    if G is not None:
        matrix += G @ G.T
    n_forced = 0 if forced is None else forced.shape[1]
    if n_forced:
        full, _ = scipy.linalg.qr(forced, mode="full")
        basis = full[:, n_forced:]
        matrix = basis.T @ matrix @ basis
    size = matrix.shape[0]
    values, vectors = scipy.linalg.eigh(matrix, subset_by_index=[size - n_components, size - 1])
    if n_forced:
        vectors = basis @ vectors
    return _descending(values, vectors)


def solve_arpack(laplacian, G, t, n_components, forced=None, *, tol=0.0, v0=None, verbose=0):
    """Leading eigenpairs by implicitly restarted Lanczos (ARPACK).

    The operator is applied matrix-free: one solve with the pinned
    factorization and two thin products per iteration. Same parameters and
    returns as :func:`solve_dense`, plus ARPACK's tolerance ``tol`` (0 means
    machine precision), start vector ``v0``, and ``verbose`` (2 prints the
    number of operator applications).

    Raises
    ------
    ConvergenceError
        If ARPACK does not converge.
    """
    n_vertices = laplacian.n_vertices
    n_forced = 0 if forced is None else forced.shape[1]
    if n_components >= n_vertices - n_forced:
        raise ValueError(
            f"solver='arpack' needs n_components < {n_vertices - n_forced} (the dimension of "
            f"the problem), got {n_components}; use solver='dense'."
        )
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
            f"ARPACK did not converge for {n_components} eigenpairs "
            f"({len(exc.eigenvalues)} converged); raise tol or use solver='dense'."
        ) from exc
    if verbose >= 2:
        print(f"[ARPACK] {n_components} pairs, ncv={ncv}: {applications[0]} operator "
              f"applications", flush=True)
    return _descending(values, project_out(forced, vectors))


# --- block Lanczos for one problem ----------------------------------------------------
# The block width of "lanczos": a CHOLMOD solve with 4 right-hand sides costs about 0.4
# of 4 single solves, and for 100 pairs the Krylov space of 4-column blocks needs about
# as many vectors as ARPACK needs applications. 3-, 6- and 8-column blocks were slower
# at 40k and 164k vertices (benchmarks/solver.py --stages). Below 25 pairs one vector
# at a time is as fast, and faster for one pair.
LANCZOS_BLOCK = 4


def lanczos_block(n_components):
    """The block width of "lanczos" for ``n_components`` pairs."""
    return 1 if n_components < 25 else LANCZOS_BLOCK


def lanczos_capacity(dimension, n_components, block=LANCZOS_BLOCK):
    """The most vectors "lanczos" may hold for ``n_components`` pairs."""
    return min(dimension, max(6 * n_components, n_components + 40 * block))


def _ritz_check_size(next_check, n_components, block):
    """The basis size from which the next Rayleigh-Ritz check is due."""
    return max(next_check, n_components + 2 * block)


def solve_lanczos(laplacian, G, t, n_components, forced=None, *, tol=0.0, random_state=None,
                  block=None, capacity=None, verbose=0):
    """Leading eigenpairs by block Lanczos with full reorthogonalization,
    checked for pairs the Krylov space missed.

    A Krylov space from a block of ``b`` columns holds at most ``b``
    directions of an eigenspace (in exact arithmetic), so an eigenvalue of
    multiplicity above ``b`` (on a symmetric shape: a round sphere, two equal
    parts) would lose its other directions, with every residual small. After
    each solve :func:`_missed_pair` runs a few Lanczos steps on the operator
    with the pairs found removed, from a fresh random block: a Ritz value
    above the smallest pair found proves a missed pair, and the solve starts
    again with blocks twice as wide. So does a solve with blocks narrower
    than ``LANCZOS_BLOCK`` that fills its basis unconverged (where rounding
    brings in copies of a repeated eigenvalue one by one). Returns None where
    :func:`_lanczos` does with wider blocks, or where blocks of
    ``_MAX_BLOCK`` columns still miss a pair.

    Same parameters and returns as :func:`_lanczos`.
    """
    block = lanczos_block(n_components) if block is None else block
    while True:
        result = _lanczos(laplacian, G, t, n_components, forced, tol=tol,
                          random_state=random_state, block=block, capacity=capacity,
                          verbose=verbose)
        if result is None:
            # Blocks narrower than LANCZOS_BLOCK fill their smaller basis unconverged
            # where further copies of a repeated eigenvalue appear from rounding.
            if block >= LANCZOS_BLOCK:
                return None
            reason = "not converged"
        elif n_components == 1 or not _missed_pair(
                laplacian, G, t, forced, *result, block, random_state, verbose):
            return result
        else:
            reason = "a pair was missed"
        if 2 * block > _MAX_BLOCK:
            return None
        block *= 2
        if verbose >= 2:
            print(f"[Lanczos] {reason}: again with {block}-column blocks", flush=True)


# After a solve, this many Lanczos steps look for a missed pair. On a round sphere of
# 2,562 vertices (120 fits: 8 to 70 pairs, mu from 1e-3 to 1, four seeds) 6 steps found
# every missed pair; of the 60 fits of 8 to 40 pairs, 5 steps left 6 wrong and 3 or 4
# steps 12, all by pairs close to the last one.
_PROBE_STEPS = 6
# The widest block tried for an eigenvalue of high multiplicity.
_MAX_BLOCK = 64


def _missed_pair(laplacian, G, t, forced, theta, Z, block, random_state, verbose):
    """Whether ``M`` has a direction orthogonal to the Ritz vectors ``Z`` whose
    Rayleigh quotient passes the smallest Ritz value ``theta[-1]`` (beyond
    rounding): then ``Z`` misses a leading pair. Found with high probability
    by :func:`_complement_top`, not with certainty.
    """
    tic = time.perf_counter()
    rng = np.random.default_rng(random_state.randint(np.iinfo(np.int32).max))
    top = _complement_top(laplacian, G, t, forced, Z, block, rng)
    if verbose >= 2:
        print(f"[Lanczos] check for missed pairs: largest Rayleigh quotient off the "
              f"{len(theta)} pairs {top:.6g}, smallest pair {theta[-1]:.6g}; "
              f"{time.perf_counter() - tic:.2f} s", flush=True)
    return _passes_last(top, theta)


def _passes_last(quotient, theta):
    """Whether a Rayleigh quotient found off the Ritz pairs ``theta`` passes the
    smallest of them beyond rounding: a proof that a leading pair was missed."""
    return quotient > theta[-1] + _allowed_residuals(theta, 1e-10)[-1]


def _complement_top(laplacian, G, t, forced, deflate, block, rng):
    """The largest Rayleigh quotient of ``M`` found on the complement of the
    orthonormal columns ``deflate`` (and of ``forced``) by ``_PROBE_STEPS``
    steps of block Lanczos (``block`` columns, at least 4) from a random
    block: a lower bound of the largest eigenvalue of ``M`` there, and near it
    where that eigenvalue stands apart; 0 if the complement is empty.
    """
    n_vertices = deflate.shape[0]
    n_forced = 0 if forced is None else forced.shape[1]
    room = n_vertices - n_forced - deflate.shape[1]
    block = min(max(block, LANCZOS_BLOCK), room)
    if block <= 0:
        return 0.0
    operator = _BlockOperator(laplacian, G, t, forced, block)
    scratch = operator.scratch
    steps = max(1, min(_PROBE_STEPS, room // block))
    V = np.zeros((n_vertices, steps * block), order="F")
    T = np.zeros((steps * block, steps * block))
    with one_blas_pool("numpy"):
        Q = project_out(deflate, project_out(forced, rng.standard_normal((n_vertices, block))))
        V[:, :block] = np.linalg.qr(Q)[0]
        start, stop, previous = 0, block, 0
        scale = np.finfo(float).tiny
        while True:
            W = operator(V[:, start:stop])
            # The last block's remainder is not used, and its coefficients on V, which
            # is orthogonal to deflate, are the same without the projection.
            if stop < V.shape[1]:
                _orthogonalize(W, deflate, deflate.shape[1], deflate.shape[1], scratch)
            coefficients = _orthogonalize(W, V, previous, stop, scratch)
            T[:stop, start:stop] = coefficients
            scale = max(scale, np.abs(coefficients).max())
            if stop == V.shape[1]:
                break
            R = _cholesky_qr(W, V[:, stop:stop + block], scratch)
            if _qr_failed(R, scale):
                break  # the complement is exhausted
            T[stop:stop + block, start:stop] = R
            previous, start, stop = start, stop, stop + block
    T = T[:stop, :stop]
    return float(np.linalg.eigvalsh(0.5 * (T + T.T))[-1])


def _lanczos(laplacian, G, t, n_components, forced=None, *, tol=0.0, random_state=None,
             block=None, capacity=None, verbose=0):
    """Leading eigenpairs by block Lanczos with full reorthogonalization.

    The basis ``B`` grows by blocks of ``block`` columns, each the operator
    applied to the last block (one sparse solve with ``block`` right-hand
    sides), orthogonalized against the last two blocks and then against the
    whole basis, once more where that removed much ("twice is enough"); no
    restart. The blocks come in rounds (:func:`_chained_round`): a chain of
    up to ``_MAX_LAG + 1`` blocks, each the operator applied to the one
    before after the local pass only, orthogonalized against the whole basis
    in one pass; the lag adapts to how much orthogonality the chain loses.
    The computed coefficients ``H`` satisfy ``M B = B H + Q R E^T``
    (``Q R`` the next block) to rounding, so a Ritz pair ``(theta, B y)`` of
    the symmetric part of ``H`` has the true residual
    ``||M B y - theta B y|| <= ||H y - theta y|| + ||R y_last||`` (plus the
    rounding removed from the forced span), and it is
    accepted only when that meets ``tol * theta + 1e-13 * theta_max``
    (``tol=0`` meaning ``1e-12``).

    Same parameters and returns as :func:`solve_dense`, plus ``tol``,
    ``random_state`` (a :class:`numpy.random.RandomState` for the start
    block), ``block`` (default :func:`lanczos_block`), ``capacity`` (default
    :func:`lanczos_capacity`) and
    ``verbose`` (2 prints each check). Returns None if the basis is full, or
    the space exhausted, before every pair meets the tolerance.
    """
    tol = 1e-12 if tol == 0 else tol
    n_vertices = laplacian.n_vertices
    n_forced = 0 if forced is None else forced.shape[1]
    dimension = n_vertices - n_forced
    block = lanczos_block(n_components) if block is None else block
    block = max(1, min(block, dimension))
    capacity = lanczos_capacity(dimension, n_components, block) if capacity is None else capacity
    capacity = max(capacity, block)
    rng = np.random.default_rng(random_state.randint(np.iinfo(np.int32).max))
    operator = _BlockOperator(laplacian, G, t, forced, block)
    scratch = operator.scratch
    B = np.zeros((n_vertices, capacity), order="F")  # pages are touched only when used
    H = np.zeros((capacity + block, capacity))
    spare = np.empty((n_vertices, block), order="F")  # the next block when the basis is full
    workspace = np.empty((n_vertices, block * (_MAX_LAG + 1)), order="F")  # for rounds
    clock = {"operator": 0.0, "orthogonalization": 0.0, "Ritz checks": 0.0}
    rounds = {}  # how many rounds of each lag (0: one block on its own)
    with one_blas_pool("numpy"):
        Q = project_out(forced, rng.standard_normal((n_vertices, block)))
        Q = np.linalg.qr(project_out(forced, np.linalg.qr(Q)[0]))[0]
        start, stop, previous = 0, block, 0
        B[:, :block] = Q
        next_check = 3 * n_components
        scale = np.finfo(float).tiny  # the largest coefficient so far, ~ ||M||
        dropped = []  # per block, what the step from it dropped (enters the bound)
        lag = min(1, _MAX_LAG) if block >= LANCZOS_BLOCK else 0
        while True:
            chained = None
            # A round ends where the next Ritz check is due, not past it.
            due = _ritz_check_size(next_check, n_components, block)
            used = min(lag, max(0, -(-(due - stop) // block)))  # blocks to reach it
            if used and stop + block * (used + 1) <= capacity:
                tic = time.perf_counter()
                chained = _chained_round(operator, B, H, previous, start, stop, used, scale,
                                         forced, workspace)
                seconds = time.perf_counter() - tic
                if chained is None:  # a QR failed or the chain lost orthogonality
                    lag = used - 1
                    clock["orthogonalization"] += seconds
                else:
                    round_dropped, scale, losses, operator_seconds = chained
                    dropped.extend(round_dropped)
                    clock["operator"] += operator_seconds
                    clock["orthogonalization"] += seconds - operator_seconds
                    rounds[used] = rounds.get(used, 0) + 1
                    full = False
                    start, stop = stop + block * (used - 1), stop + block * used
                    previous = start - block
                    if used == lag or losses[-1] > _LAG_LOSS:
                        lag = _next_lag(used, losses)
            if chained is None:
                tic = time.perf_counter()
                W = operator(B[:, start:stop])
                toc = time.perf_counter()
                coefficients = _orthogonalize(W, B, previous, stop, scratch)
                lost = float(np.linalg.norm(_remove_forced(forced, W, scratch)))
                scale = max(scale, np.abs(coefficients).max())
                full = stop + block > capacity
                target = spare if full else B[:, stop:stop + block]
                R = _cholesky_qr(W, target, scratch)
                if _qr_failed(R, scale):
                    Q, R, refilled = _refill(W, B[:, :stop], forced, rng, _DROP_RTOL * scale)
                    target[:] = Q
                    lost += refilled
                dropped.append(lost)
                H[:stop, start:stop] = coefficients
                H[stop:stop + block, start:stop] = R
                rounds[0] = rounds.get(0, 0) + 1
                clock["operator"] += toc - tic
                clock["orthogonalization"] += time.perf_counter() - toc
            if full or stop >= _ritz_check_size(next_check, n_components, block):
                tic = time.perf_counter()
                result = _lanczos_ritz(H, B, start, stop, block, n_components, tol, dropped,
                                       verbose)
                clock["Ritz checks"] += time.perf_counter() - tic
                if result is not None or full:
                    if verbose >= 2:
                        state = "converged" if result is not None else "full, not converged"
                        chains = ", ".join(f"{count} of {used + 1}" for used, count
                                           in sorted(rounds.items()))
                        print(f"[Lanczos] {state} at {stop} vectors in {stop // block} blocks "
                              f"(rounds of blocks: {chains}); "
                              + ", ".join(f"{k} {v:.2f} s" for k, v in clock.items()),
                              flush=True)
                    return result
                next_check = stop + block * max(1, int(round(0.04 * stop / block)))
            previous, start, stop = start, stop, stop + block


# --- rounds of chained blocks -------------------------------------------------------
# A round applies the operator to up to _MAX_LAG + 1 blocks in a chain, each formed from
# the one before by the local pass alone, and then orthogonalizes them against the basis
# together: the two products of that pass read the basis once for all of them. With 16
# columns they cost 1.4 times as much as with 4 at 10k vertices, 1.8 times at 164k,
# where block by block they would cost 4 times as much. Blocks narrower than
# LANCZOS_BLOCK (fewer than 25 pairs, small bases) go one at a time: on a round sphere
# with one-vector blocks, rounds left the residual bound just short where single steps
# met it, and further copies of a repeated eigenvalue then kept it from converging.
_MAX_LAG = 3
# Each block of a chain is further from orthogonal to the basis than the one before, by
# about 1000 where the data's pairs converge at once (1e-13, 1e-10, 1e-7 for chains of
# 4 on the 10k-vertex bumpy sphere). The lag of the next round keeps the last block's
# loss below _LAG_LOSS; a round whose last block passes _LAG_DISCARD is discarded.
_LAG_LOSS = 1e-6
_LAG_DISCARD = 1e-4


def _next_lag(lag, losses):
    """The lag of the next round, from the losses of orthogonality of this round's
    chain (the largest coefficient of each of its blocks on the basis)."""
    eps = np.finfo(float).eps
    growth = losses[-1] / max(losses[-2] if lag > 1 else eps, eps)
    if losses[-1] > _LAG_LOSS:
        return max(1, lag - 1)
    if losses[-1] * growth <= _LAG_LOSS:
        return min(_MAX_LAG, lag + 1)
    return lag


def _remove_forced(forced, W, scratch):
    """Remove the forced span from ``W`` in place (rounding in the basis would carry
    it back in, to grow there step by step); returns the coefficients removed,
    ``F^T W`` (zeros without a forced span)."""
    if forced is None:
        return np.zeros((0, W.shape[1]))
    return remove_span(forced, W, scratch)


def _chained_round(operator, B, H, previous, start, stop, lag, scale, forced, workspace):
    """Block ``j = B[:, start:stop]`` and the ``lag`` blocks after it, in one round.

    The operator is applied to block ``j`` and then to each block of the
    chain ``K_1 .. K_lag`` it starts, each after the local pass against the
    two blocks before it only: ``M K_i = K_(i-1) g_i + K_i g'_i + K_(i+1)
    R_(i+1)``, with ``K_(lag+1) = Y`` the last; each block has orthonormal
    columns from one pass of Cholesky QR. One pass over the basis then takes
    ``S = B^T Z`` out of ``Z = [K, Y]``, and Cholesky QR of ``Z - B S`` (one
    pass, as ``Z`` is near orthonormal) gives the round's orthonormal
    blocks, ``Z = B S + N R_Z``, stored in ``B[:, stop:]``. The operator was
    applied to ``K``, not to ``N``; with
    ``K = B S_K + N R_K`` and the recurrence of the earlier blocks,
    ``M B S_K = B H S_K + N_1 R_Z11 R_1 S_Kj``, so that
    ``M N R_K = B (tau + S T - H S_K) + N (R_Z T - R_Z1 R_1 S_Kj)``, with
    ``T`` the chain's coefficients and ``tau`` its part on block ``j``: the
    columns of ``H`` for block ``j`` and the chain, from small matrices,
    exact to rounding like those of a block-by-block step.

    Returns ``(dropped, scale, losses, operator seconds)``: the bound's
    entries for the round's ``lag + 1`` column blocks, the largest
    coefficient so far, and the chain's losses of orthogonality (the largest
    coefficient of each block of ``K`` on the basis); or None where a QR
    fails or the chain lost too much (``B[:, :stop]`` and ``H`` unchanged).
    ``workspace`` is a buffer of at least ``(n_vertices, block * (lag + 1))``.
    """
    block = stop - start
    n_new = block * (lag + 1)
    scratch = operator.scratch
    Z = B[:, stop:stop + n_new]  # the round's blocks are formed in place
    local_coefficients, chain_R, chain_lost = [], [], []
    seconds = 0.0
    current, local = B[:, start:stop], B[:, previous:stop]
    for i in range(lag + 1):
        tic = time.perf_counter()
        W = operator(current)
        seconds += time.perf_counter() - tic
        local_coefficients.append(remove_span(local, W, scratch))
        chain_lost.append(_remove_forced(forced, W, scratch))
        # One pass each: the blocks' orthonormal columns make Z near orthonormal, and
        # one pass of Cholesky QR on Z then orthonormalizes it to rounding (below).
        current = Z[:, i * block:(i + 1) * block]
        R = _cholesky_qr(W, current, scratch, passes=1)
        if _qr_failed(R, scale):
            return None
        chain_R.append(R)
        if i == lag:
            break
        local = B[:, (start if i == 0 else stop + (i - 1) * block):stop + (i + 1) * block]
    basis = B[:, :stop]
    buffer = workspace[:, :n_new]
    # One product reads the basis and Z once for both S = B^T Z and Z^T Z, as Z
    # follows the basis in B.
    product = B[:, :stop + n_new].T @ Z
    S, ZtZ = product[:stop], product[stop:]
    losses = [float(np.abs(S[:, i * block:(i + 1) * block]).max()) for i in range(lag)]
    if losses[-1] > _LAG_DISCARD:
        return None
    np.matmul(basis, S, out=buffer)
    Z -= buffer
    C = _remove_forced(forced, Z, buffer)
    # The Gram matrix of Z - B S - F C, with B and F orthonormal and F^T B = 0.
    gram = ZtZ - S.T @ S - C.T @ C
    before = np.diag(ZtZ)
    if np.any(np.diag(gram) <= 0.25 * before):  # removed much: once more
        again = basis.T @ Z
        np.matmul(basis, again, out=buffer)
        Z -= buffer
        S += again
        C = C + _remove_forced(forced, Z, buffer)
        gram = None
    RZ = _cholesky_qr(Z, Z, buffer, gram=gram)
    if _qr_failed(RZ, scale):
        return None

    R1 = chain_R[0]
    # Block j: M Q_j = B h_0 + K_1 R_1, and K_1 = B S_1 + N_1 R_Z11.
    H[:stop, start:stop] = S[:, :block] @ R1
    H[previous:stop, start:stop] += local_coefficients[0]
    H[stop:stop + n_new, start:stop] = 0.0
    H[stop:stop + block, start:stop] = RZ[:block, :block] @ R1
    # The chain: M K = Q_j tau + Z T.
    T = np.zeros((n_new, lag * block))
    top = np.zeros((stop, lag * block))
    for i in range(lag):
        g = local_coefficients[i + 1]
        columns = slice(i * block, (i + 1) * block)
        if i == 0:
            top[start:stop, columns] = g[:block]
        else:
            T[(i - 1) * block:i * block, columns] = g[:block]
        T[i * block:(i + 1) * block, columns] = g[block:]
        T[(i + 1) * block:(i + 2) * block, columns] = chain_R[i + 1]
    SK = S[:, :lag * block]
    top += S @ T - H[:stop, :stop] @ SK
    bottom = RZ @ T - RZ[:, :block] @ (R1 @ SK[start:stop])
    # R_K^-1 of the upper triangular R_K: an LU without row exchanges, as exact as a
    # triangular solve, at a fraction of scipy's call overhead for three of them.
    RK_inv = np.linalg.inv(RZ[:lag * block, :lag * block])
    H[:stop, stop:stop + lag * block] = top @ RK_inv
    H[stop:stop + n_new, stop:stop + lag * block] = bottom @ RK_inv

    # What the forced span took, F E, carried through the relations above: M Q_j
    # misses F (C_1 R_1 + c_0), M K misses F (C T + c_chain - E_j S_Kj), times R_K^-1.
    missed_j = C[:, :block] @ R1 + chain_lost[0]
    missed_K = (C @ T + np.hstack(chain_lost[1:]) - missed_j @ SK[start:stop]) @ RK_inv
    dropped = [float(np.linalg.norm(missed_j))] + [
        float(np.linalg.norm(missed_K[:, i * block:(i + 1) * block])) for i in range(lag)]
    formed = H[:stop + n_new, start:stop + lag * block]
    scale = max(scale, np.abs(formed).max(),
                max(np.abs(g).max() for g in local_coefficients))
    return dropped, scale, losses, seconds


class _BlockOperator:
    """``Pi (t L^+ + G G^T) Q`` for blocks ``Q`` in ``range(Pi)``, into buffers reused
    from block to block: a new array per intermediate costs its page faults, together
    about a third of the sparse solve.

    The result (``out``) and ``scratch`` are column-major, like the basis: numpy's
    loops over a row-major block of 4 columns run 4 entries at a time (a rank-one
    update of one took 145 us at 10k vertices, against 13 us column-major). Only
    the sparse solve takes and gives row-major blocks, reached through transposed
    views.
    """

    def __init__(self, laplacian, G, t, forced, block):
        n_vertices = laplacian.n_vertices
        self.laplacian, self.G, self.t, self.forced = laplacian, G, t, forced
        shape = (n_vertices, block)
        # The solve's row-major buffers, and the column-major result and scratch.
        self.rhs, self.solved = (np.empty(shape), np.empty(shape)) if t > 0 else (None, None)
        self.out = np.empty(shape, order="F")
        self.scratch = np.empty(shape, order="F")
        # Where the forced span holds the constants (kept constants, lambda_1), the
        # projection at the end takes them out of the solve's result: L^+'s own copy and
        # projection of it can go. Its projection of the right-hand side stays, as the
        # pinned solve needs right-hand sides that sum to zero: a block off the constants
        # by rounding alone is off them by more once divided by a small R (3e-13 on a
        # 642-vertex sphere).
        null = laplacian._null_basis()
        self.in_range = t > 0 and forced is not None and null.shape[1] > 0 and (
            np.linalg.norm(project_out(forced, null)) <= 1e-10)
        if self.in_range:
            self.null = null
            self.sqrt_mass = np.sqrt(laplacian.mass)[None, :]  # a row, for transposed views
            self.scaled_sqrt_mass = t * self.sqrt_mass
        elif t > 0:
            self.row_scratch = np.empty(shape)

    def __call__(self, Q):
        out, scratch = self.out, self.scratch
        if self.in_range:
            rhs, solved = self.rhs, self.solved
            np.copyto(scratch, Q)
            remove_span(self.null, scratch, out)
            np.multiply(scratch.T, self.sqrt_mass, out=rhs.T)  # (Q - N N^T Q) sqrt(mass)
            self.laplacian._factor().solve_into(rhs, solved)
            np.multiply(solved.T, self.scaled_sqrt_mass, out=out.T)
        elif self.t > 0:
            solved = self.solved
            apply_pinv_into(self.laplacian, Q, solved, self.rhs, self.row_scratch)
            np.multiply(solved.T, self.t, out=out.T)
        else:
            out.fill(0.0)
        if self.G is not None:
            np.matmul(self.G, self.G.T @ Q, out=scratch)
            out += scratch
        if self.forced is not None:
            remove_span(self.forced, out, scratch)
        return out


def _orthogonalize(W, B, previous, stop, scratch):
    """Remove from ``W``, in place, the span of ``B[:, :stop]``: first its last two
    blocks (``B[:, previous:stop]``, where the Lanczos recurrence puts nearly all of
    it), then the whole basis, twice if once removed much. Returns the coefficients."""
    coefficients = np.zeros((stop, W.shape[1]))
    if previous < stop:
        coefficients[previous:stop] = remove_span(B[:, previous:stop], W, scratch)
    for _ in range(2):
        before = np.linalg.norm(W)
        coefficients += remove_span(B[:, :stop], W, scratch)
        if np.linalg.norm(W) > 0.5 * before:
            break
    return coefficients


# Cholesky QR makes one pass only on a block whose Gram matrix, scaled to a unit
# diagonal, is within this (Frobenius norm) of the identity.
_NEAR_ORTHOGONAL = 0.1


def _cholesky_qr(W, out, scratch, *, passes=2, gram=None):
    """``R`` of ``W = Q R`` by Cholesky QR, twice (one product per pass, where
    Householder QR of a tall block works column by column), ``Q`` into ``out``;
    None if ``W`` is too ill-conditioned for it. ``passes=1`` makes one pass;
    ``gram`` is ``W^T W`` where the caller has it.

    The second pass is skipped where the block is already near orthogonal up
    to the scale of its columns (its Gram matrix scaled to a unit diagonal
    within ``_NEAR_ORTHOGONAL`` of the identity): Cholesky QR loses
    orthogonality in proportion to the condition number of that scaled Gram
    matrix, below 1.25 there, so that one pass leaves ``Q`` orthonormal to
    rounding, as the second pass does for the near-orthonormal result of the
    first.
    """
    R = np.eye(W.shape[1])
    Q = W
    for remaining in range(passes, 0, -1):
        gram = Q.T @ Q if gram is None else gram
        try:
            upper = np.linalg.cholesky(gram).T
        except np.linalg.LinAlgError:
            return None
        diagonal = np.abs(np.diag(upper))
        if diagonal.min() <= 1e-6 * diagonal.max():
            return None
        last = remaining == 1 or _near_orthogonal(gram)
        target = out if last and out is not Q else scratch
        np.matmul(Q, np.linalg.inv(upper), out=target)
        R = upper @ R
        if last:
            if target is not out:  # W is out: through scratch
                np.copyto(out, target)
            return R
        Q, gram = target, None


def _near_orthogonal(gram):
    """Whether the Gram matrix ``gram``, scaled to a unit diagonal, is within
    ``_NEAR_ORTHOGONAL`` of the identity."""
    scale = 1.0 / np.sqrt(np.diag(gram))
    deviation = scale[:, None] * gram * scale[None, :]
    deviation[np.diag_indices_from(deviation)] -= 1.0
    return np.linalg.norm(deviation) <= _NEAR_ORTHOGONAL


def _qr_failed(R, scale):
    """Whether a block's Cholesky QR failed (None) or left a column below
    ``_DROP_RTOL * scale``, the largest coefficient so far: the block has lost rank."""
    return R is None or np.abs(np.diag(R)).min() <= _DROP_RTOL * scale


def _refill(W, basis, forced, rng, threshold):
    """``Q, R`` with ``W ~ Q R``, the columns of ``Q`` past ``W``'s numerical rank
    replaced by random ones orthogonal to ``basis`` and ``forced``; and the norm of
    what was dropped from ``W``."""
    Q, R, pivots = scipy.linalg.qr(W, mode="economic", pivoting=True)
    rank = int(np.sum(np.abs(np.diag(R)) > threshold))
    R = R[:, np.argsort(pivots)]  # W = Q R
    lost = float(np.linalg.norm(R[rank:]))
    R[rank:] = 0.0
    fresh = rng.standard_normal((W.shape[0], W.shape[1] - rank))
    kept = Q[:, :rank]
    for _ in range(2):
        fresh = project_out(kept, project_out(basis, project_out(forced, fresh)))
    Q[:, rank:] = np.linalg.qr(fresh)[0]
    return Q, R, lost


def _allowed_residuals(theta, tol):
    """What the residual bound of each Ritz pair may be: ``tol * |theta| + 1e-13 *
    |theta_max|`` (the Lanczos and Krylov solvers' acceptance rule)."""
    top = max(abs(theta[0]), np.finfo(float).tiny)
    return tol * np.abs(theta) + 1e-13 * top


def _lanczos_ritz(H, B, start, stop, block, n_components, tol, dropped, verbose):
    """The Ritz pairs of a block Lanczos basis, or None if they miss the tolerance."""
    if stop <= n_components:
        return None
    T = H[:stop, :stop]
    theta, Y = np.linalg.eigh(0.5 * (T + T.T))  # faster than a subset at these sizes
    theta, Y = theta[::-1][:n_components], Y[:, ::-1][:, :n_components]
    bound = (np.linalg.norm(T @ Y - Y * theta, axis=0)
             + np.linalg.norm(H[stop:stop + block, start:stop] @ Y[start:stop], axis=0))
    if any(dropped):
        per_block = np.linalg.norm(Y.reshape(stop // block, block, -1), axis=1)
        bound += np.asarray(dropped) @ per_block
    allowed = _allowed_residuals(theta, tol)
    if verbose >= 2:
        print(f"[Lanczos] {stop} vectors, {n_components} pairs: largest residual bound "
              f"{np.max(bound / allowed):.2g} x the tolerance", flush=True)
    if np.all(bound <= allowed):
        # Column-major like the basis, for the products over the pairs that follow.
        vectors = np.empty((B.shape[0], Y.shape[1]), order="F")
        return theta, np.matmul(B[:, :stop], Y, out=vectors)
    return None


# --- one block Krylov space for many problems --------------------------------------
# Columns of a new block whose pivoted-QR diagonal falls below this fraction of the
# block's largest column are dropped; what is dropped enters the residual bound.
_DROP_RTOL = 1e-10
# A forced subspace counts as inside the basis when its part outside is at most this.
_INSIDE_RTOL = 1e-12


def krylov_capacity(n_vertices, n_components):
    """The most vectors a basis may hold for ``n_components`` pairs."""
    return min(n_vertices - 1, max(8 * n_components, 800))


# "auto" in RegularizedPCACV uses one basis only if it holds at most this many bytes
# (B and L^+ B) and has room for KRYLOV_MIN_STEPS blocks as wide as its start.
KRYLOV_MAX_BYTES = 1 << 30
KRYLOV_MIN_STEPS = 12


def krylov_fits(n_vertices, n_components, width):
    """Whether a basis for ``n_components`` pairs from ``width`` start columns fits."""
    capacity = krylov_capacity(n_vertices, n_components)
    return (2 * 8 * capacity * n_vertices <= KRYLOV_MAX_BYTES
            and KRYLOV_MIN_STEPS * width <= capacity)


class KrylovBasis:
    """Block Krylov basis ``B`` of ``span{S, L^+ S, (L^+)^2 S, ...}``, built once.

    For ``M(t) = Pi (G G^T + t L^+) Pi`` with ``span G`` inside ``span S``,
    ``G G^T`` maps into ``span S``, so by induction the block Krylov space of
    ``M(t)`` started from ``G`` lies in that of ``L^+`` started from ``S``,
    for every ``t`` and every such ``G``: one basis serves every ``mu`` of a
    grid on every fold of a cross-validation whose rows span ``S``, and the
    refit. A forced subspace inside ``span S`` (the data span at ``mu = 0``)
    is removed in coefficient space. A few random columns in ``S`` make the
    space reach every eigenfunction, including those the data miss (an
    antisymmetric mode of symmetric data, a part that never moves).

    The Rayleigh-Ritz pairs of a problem cost a dense eigenproblem of the
    basis' size. Each is accepted only if a bound on its true residual,
    ``||M x - theta x|| <= ||H y - theta y|| + t ||E c|| + ||G_out|| ||C^T c||``,
    meets the tolerance: ``E = L^+ B - B H_L`` is formed exactly for the last
    block, and for each earlier block ``i`` its Frobenius norm enters as
    ``||E_i|| ||c_i||`` (formed when the block after it is added: the
    rounding the recurrence leaves, what the orthogonalization and the
    rank-revealing QR removed); ``G_out`` is the part of the data outside
    the basis and ``C = B^T G``.

    Parameters
    ----------
    laplacian : Laplacian
    start : ndarray of shape (n_vertices, s)
        Columns spanning the data (symmetric frame), and any random columns.
    constants : bool
        Work on the complement of the constants (the null space of ``L``):
        for problems whose forced subspace contains them.
    capacity : int
        The most vectors the basis may hold.
    rows : ndarray of shape (n_vertices, n_rows) or None
        Data (symmetric frame) inside ``span start`` whose coordinates
        ``B^T rows`` the basis keeps, so that problems whose ``G`` is a
        :class:`RowSelection` of them cost no product with ``B``.
    verbose : int, default=0
        2 prints each residual check.
    """

    def __init__(self, laplacian, start, *, constants, capacity, rows=None, verbose=0):
        self.laplacian = laplacian
        self.verbose = verbose
        self.null = laplacian._null_basis() if constants else None
        n_vertices = laplacian.n_vertices
        n_null = 0 if self.null is None else self.null.shape[1]
        self.capacity = max(1, min(capacity, n_vertices - n_null))
        # np.zeros, not np.empty: its pages come zeroed from the system, four times
        # faster to touch first here.
        self.B = np.zeros((n_vertices, self.capacity), order="F")
        self.LB = np.zeros((n_vertices, self.capacity), order="F")
        self.HL = np.zeros((0, 0))
        self.blocks = []  # (start, stop) of each block
        self.block_errors = []  # ||E_i||_F of each block but the last
        self.exhausted = False
        self._last_error = None
        self._complement = None  # (basis size, what misses_pair found beside it)
        if laplacian._lambda_1() is not None:
            laplacian._factor()
        with one_blas_pool("numpy"):
            # A copy: the orthogonalization works in place.
            self._append(project_out(self.null, np.array(start, dtype=np.float64)))
        self.rows = rows
        if rows is not None:
            self._row_coordinates = self.B[:, :self.size].T @ rows
            # The part of the rows outside the basis only shrinks as it grows.
            outside = project_out(self.null, rows) - self.B[:, :self.size] @ self._row_coordinates
            self._row_outside = np.linalg.norm(outside, axis=0)

    def row_coordinates(self):
        """``B^T rows`` for the basis as it is now."""
        have = self._row_coordinates.shape[0]
        if have < self.size:
            self._row_coordinates = np.vstack(
                [self._row_coordinates, self.B[:, have:self.size].T @ self.rows])
        return self._row_coordinates

    @property
    def size(self):
        return self.blocks[-1][1] if self.blocks else 0

    def _append(self, W):
        p = self.size
        scale = max(np.linalg.norm(W, axis=0).max(initial=0.0), np.finfo(float).tiny)
        # L^+ (last block) is, in exact arithmetic, orthogonal to every block but the
        # last two (the block three-term recurrence): those first, then the whole basis.
        previous = self.blocks[-2][0] if len(self.blocks) > 1 else p
        scratch = np.empty_like(W)
        _orthogonalize(W, self.B, previous, p, scratch)
        if self.null is not None:
            # Rounding would otherwise carry the constants into the basis, where the
            # solves (which take it to be orthogonal to them) magnify them.
            remove_span(self.null, W, scratch)
        Q, R, _ = scipy.linalg.qr(W, mode="economic", pivoting=True)
        Q = Q[:, np.abs(np.diag(R)) > _DROP_RTOL * scale]
        width = Q.shape[1]
        if width == 0 or p + width > self.capacity:
            self.exhausted = True
            return
        LQ = apply_pinv(self.laplacian, Q, orthogonal=self.null is not None)
        last = self.blocks[-1] if self.blocks else (p, p)
        # B^T L^+ Q = (L^+ B)^T Q couples only with the last block, in exact
        # arithmetic; what it leaves elsewhere enters the last block's E below.
        cross = np.zeros((p, width))
        cross[last[0]:last[1]] = self.LB[:, last[0]:last[1]].T @ Q
        corner = Q.T @ LQ
        self.HL = np.block([[self.HL, cross], [cross.T, 0.5 * (corner + corner.T)]])
        self.B[:, p:p + width] = Q
        self.LB[:, p:p + width] = LQ
        if self.blocks:
            # The last block's column of H_L is complete: its E, exactly.
            E = self._recurrence_error(len(self.blocks) - 1, p + width)
            self.block_errors.append(float(np.linalg.norm(E)))
        self.blocks.append((p, p + width))
        self._last_error = None

    def extend(self, steps):
        """Add up to ``steps`` blocks (fewer if the space is exhausted or full)."""
        with one_blas_pool("numpy"):
            for _ in range(steps):
                if self.exhausted:
                    return
                start, stop = self.blocks[-1]
                self._append(self.LB[:, start:stop].copy())

    def _recurrence_error(self, k, stop):
        """``E`` on block ``k``: ``L^+ B_k`` less its coefficients in ``H_L`` on the
        blocks from ``k - 1`` to column ``stop`` (where the recurrence puts them)."""
        start, end = self.blocks[k]
        lo = self.blocks[k - 1][0] if k > 0 else start
        return self.LB[:, start:end] - self.B[:, lo:stop] @ self.HL[lo:stop, start:end]

    def _last_block_error(self):
        """``R`` of the QR of ``E`` on the last block: ``||E c|| = ||R c||`` there."""
        if self._last_error is None:
            E = self._recurrence_error(len(self.blocks) - 1, self.size)
            self._last_error = np.linalg.qr(E, mode="r")
        return self._last_error

    def ritz(self, G, t, n_components, forced=None, tol=0.0):
        """Ritz pairs of one problem, or None if they do not meet the tolerance.

        Parameters
        ----------
        G : ndarray of shape (n_vertices, s) or None
            Data factor (symmetric frame).
        t : float
            Weight of ``L^+``.
        n_components : int
            Number of pairs wanted.
        forced : ndarray of shape (n_vertices, f) or None
            Orthonormal columns whose span is excluded; with ``constants``
            they must contain the null basis or lie beside it.
        tol : float
            Relative residual tolerance (0 means ``1e-10``).

        Returns
        -------
        values : ndarray of shape (n_components,), descending
        coefficients : ndarray of shape (size, n_components)
            The Ritz vectors are ``B[:, :size] @ coefficients``.
        """
        tol = 1e-10 if tol == 0 else tol
        p = self.size
        B = self.B[:, :p]
        H = t * self.HL
        C = np.zeros((p, 0))
        outside = 0.0
        if isinstance(G, RowSelection):
            C, outside = G.coordinates(self)
            H = H + C @ C.T
        elif G is not None:
            G = project_out(self.null, G)
            C = B.T @ G
            outside = float(np.linalg.norm(G - B @ C))
            H = H + C @ C.T
        Z = None
        if forced is not None:
            F = project_out(self.null, forced)
            Fc = B.T @ F
            if np.linalg.norm(F - B @ Fc) > _INSIDE_RTOL * max(1.0, np.linalg.norm(F)):
                return None
            U, singular, _ = np.linalg.svd(Fc, full_matrices=False)
            U = U[:, singular > 1e-10 * max(1.0, singular.max(initial=0.0))]
            if U.shape[1]:
                Z = scipy.linalg.qr(U, mode="full")[0][:, U.shape[1]:]
                H = Z.T @ H @ Z
        m = H.shape[0]
        if m < n_components + 1:
            return None
        # numpy's LAPACK runs in the BLAS pool this method holds (see solve).
        theta, Y = np.linalg.eigh(0.5 * (H + H.T))
        theta, Y = theta[::-1][:n_components], Y[:, ::-1][:, :n_components]
        coefficients = Y if Z is None else Z @ Y
        bound = np.linalg.norm(H @ Y - Y * theta, axis=0)
        start, stop = self.blocks[-1]
        error = np.linalg.norm(self._last_block_error() @ coefficients[start:stop], axis=0)
        for (lo, hi), block_error in zip(self.blocks, self.block_errors):
            error += block_error * np.linalg.norm(coefficients[lo:hi], axis=0)
        bound += t * error
        if outside:
            bound += outside * np.linalg.norm(C.T @ coefficients, axis=0)
        allowed = _allowed_residuals(theta, tol)
        if self.verbose >= 2:
            print(f"[Krylov] {p} vectors, {n_components} pairs: largest residual bound "
                  f"{np.max(bound / allowed):.2g} x the tolerance", flush=True)
        if np.all(bound <= allowed):
            return theta, coefficients
        return None

    def misses_pair(self, t, theta):
        """Whether a problem's Ritz values ``theta`` (of weight ``t``) miss a pair.

        On the complement of the basis every problem's operator is at least
        ``t L^+`` there (its data lie inside, or add ``G_out G_out^T``), so a
        Rayleigh quotient of ``L^+`` found there above ``theta[-1] / t``
        proves an eigenvalue the basis missed: one of a multiplicity above
        the random columns' count (a symmetric shape). The quotient is found
        by :func:`_complement_top` once per basis size.
        """
        if t <= 0:
            return False
        if self._complement is None or self._complement[0] != self.size:
            top = _complement_top(self.laplacian, None, 1.0, self.null,
                                  self.B[:, :self.size], LANCZOS_BLOCK,
                                  np.random.default_rng(self.size))
            self._complement = (self.size, top)
        return _passes_last(t * self._complement[1], theta)

    def solve(self, G, t, n_components, forced=None, tol=0.0, *, dense=True):
        """Ritz pairs of one problem, growing the basis as needed; None if it cannot.

        Returns ``(values, vectors)`` like :func:`solve_dense`; with
        ``dense=False`` the vectors are an :class:`InBasis`.
        """
        width = max(self.blocks[-1][1] - self.blocks[-1][0], 1)
        self.extend(max(0, int(np.ceil((3 * n_components - self.size) / width))))
        step = max(1, int(np.ceil(n_components / width / 3)))
        while True:
            # One BLAS pool: scipy's eigh on one thread beats both pools contending.
            with one_blas_pool("numpy"):
                result = self.ritz(G, t, n_components, forced, tol)
            if result is not None:
                values, coefficients = result
                if self.misses_pair(t, values):
                    return None
                vectors = InBasis(self, coefficients)
                return values, (vectors.dense() if dense else vectors)
            if self.exhausted:
                return None
            self.extend(step)


class RowSelection:
    """The data factor ``G`` of some of a :class:`KrylovBasis`' rows, not formed.

    ``G = (rows[:, indices] - their mean, if center) / sqrt(max(len - 1, 1))``.
    """

    def __init__(self, indices, center):
        self.indices = np.asarray(indices)
        self.center = center

    def coordinates(self, basis):
        """``(B^T G, a bound on ||G - B B^T G||)`` for ``basis`` as it is now."""
        C = basis.row_coordinates()[:, self.indices]
        if self.center:
            C = C - C.mean(axis=1, keepdims=True)
        denominator = np.sqrt(max(len(self.indices) - 1, 1))
        outside = float(np.linalg.norm(basis._row_outside[self.indices])) / denominator
        return C / denominator, outside


class InBasis:
    """Vectors ``B[:, :size] @ coefficients`` of a :class:`KrylovBasis`, not formed."""

    def __init__(self, basis, coefficients):
        self.basis = basis
        self.coefficients = coefficients
        self.shape = (basis.B.shape[0], coefficients.shape[1])

    def dense(self):
        return self.basis.B[:, :self.coefficients.shape[0]] @ self.coefficients

    def project(self, BtY):
        """``vectors^T Y``, given ``BtY = B[:, :k]^T Y`` for some ``k >= size``."""
        return self.coefficients.T @ BtY[:self.coefficients.shape[0]]


def stack(parts):
    """The columns of ``parts`` (arrays and :class:`InBasis`) as one dense array, in
    column-major order: its transpose, the components, then has contiguous rows."""
    dense = [part.dense() if isinstance(part, InBasis) else part for part in parts]
    out = np.empty((dense[0].shape[0], sum(part.shape[1] for part in dense)), order="F")
    column = 0
    for part in dense:
        out[:, column:column + part.shape[1]] = part
        column += part.shape[1]
    return out


def krylov_start(laplacian, data, n_random, random_state):
    """Start block of a :class:`KrylovBasis`: an orthonormal basis of ``data``'s span
    (symmetric frame) and ``n_random`` unit random columns from ``random_state``."""
    span = np.zeros((laplacian.n_vertices, 0))
    if data is not None and data.size and np.any(data):
        Q, R, _ = scipy.linalg.qr(data, mode="economic", pivoting=True)
        span = Q[:, np.abs(np.diag(R)) > 1e-13 * np.abs(R[0, 0])]
    rng = np.random.default_rng(random_state.randint(np.iinfo(np.int32).max))
    extra = rng.standard_normal((laplacian.n_vertices, n_random))
    extra /= np.linalg.norm(extra, axis=0)
    return np.hstack([span, extra])


# Random columns added to the data in a Krylov start block.
N_RANDOM = 4


# --- the problem of one fit ----------------------------------------------------------
def _orthonormal_columns(matrix, rtol=1e-10):
    """Orthonormal basis of the column span of ``matrix`` (numerically nonzero part)."""
    if matrix.shape[1] == 0:
        return matrix
    U, singular, _ = np.linalg.svd(matrix, full_matrices=False)
    if singular.size == 0 or singular[0] == 0:
        return U[:, :0]
    return U[:, singular > rtol * max(1.0, singular[0])]


def solve_problem(laplacian, G, t, n_wanted, *, mu_zero, keep_constants, eig, label):
    """The leading ``n_wanted`` components of a fit, in the symmetric frame.

    Places the forced functions first (the constants for ``keep_constants``;
    at ``mu = 0`` the data span) and asks ``eig(G, t, n, forced)`` for the
    rest: a callable returning ``(values, vectors, label)``, the vectors an
    array or an :class:`InBasis`.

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
        kept = null @ rotation[:, ::-1][:, :n_const]
        if n_wanted == n_const:
            return kept_values, [kept], label
        values, vectors, used = eig(G, t, n_wanted - n_const, null)
        return np.concatenate([kept_values, values]), [kept, vectors], used

    # mu = 0: A-weighted PCA from the thin SVD of G, then the mu -> 0+ limit.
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
