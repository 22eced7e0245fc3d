"""Block Lanczos with full reorthogonalization for the problem of one fit.

The basis grows in rounds of chained blocks, each round's chain
orthogonalized against the basis in one pass; a Rayleigh-Ritz check at
growing intervals accepts the leading pairs by a bound on their residuals,
and a short probe on the complement of the pairs found checks for pairs the
Krylov space missed (an eigenvalue repeated more often than the block is
wide).
"""

import time

import numpy as np
import scipy.linalg

from .._operators import inner, one_blas_pool, project_out, remove_span
from ._blocks import (
    _DROP_RTOL,
    LANCZOS_BLOCK,
    _allowed_residuals,
    _BlockOperator,
    _cholesky_qr,
    _complement_top,
    _orthogonalize,
    _passes_last,
    _qr_failed,
)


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


# The widest block tried for an eigenvalue of high multiplicity.
_MAX_BLOCK = 64


def _missed_pair(laplacian, G, t, forced, theta, Z, block, random_state, verbose,
                 label="Lanczos"):
    """Whether ``M`` has a direction orthogonal to the Ritz vectors ``Z`` whose
    Rayleigh quotient passes the smallest Ritz value ``theta[-1]`` (beyond
    rounding): then ``Z`` misses a leading pair. Found with high probability
    by :func:`_complement_top`, not with certainty. ``label`` names the
    solver in what ``verbose`` prints.
    """
    tic = time.perf_counter()
    rng = np.random.default_rng(random_state.randint(np.iinfo(np.int32).max))
    top = _complement_top(laplacian, G, t, forced, Z, block, rng)
    if verbose >= 2:
        print(f"[{label}] check for missed pairs: largest Rayleigh quotient off the "
              f"{len(theta)} pairs {top:.6g}, smallest pair {theta[-1]:.6g}; "
              f"{time.perf_counter() - tic:.2f} s", flush=True)
    return _passes_last(top, theta)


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
    product = inner(B[:, :stop + n_new], Z)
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
        again = inner(basis, Z)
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
