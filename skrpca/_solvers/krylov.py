"""One block Krylov space of ``L^+`` for many problems: every ``mu`` of a grid
on every fold of a cross-validation, and the refit."""

import numpy as np
import scipy.linalg

from .._operators import apply_pinv, inner, one_blas_pool, project_out, remove_span
from ._blocks import (
    _DROP_RTOL,
    LANCZOS_BLOCK,
    _allowed_residuals,
    _cholesky_qr,
    _complement_top,
    _orthogonalize,
    _passes_last,
    leading_eigh,
)


# A forced subspace counts as inside the basis when its part outside is at most this.
_INSIDE_RTOL = 1e-12

# A new block whose columns, once orthogonal to the basis, have a condition number
# above this is made orthogonal to it once more after its QR, which multiplies
# what is left of the basis in it by that number (1e-9 of it at 1e7).
_REORTHOGONALIZE = 1e4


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
        # L^+ of each block, as the solves return it (C order): only ever used a block
        # at a time, and a copy into the column-major B's shape was a transposition.
        self.LB = []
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
            self._append(project_out(self.null, np.array(start, dtype=np.float64, order="F")))
        self.rows = rows
        if rows is not None:
            self._row_coordinates = inner(self.B[:, :self.size], rows)
            # The part of the rows outside the basis only shrinks as it grows.
            outside = project_out(self.null, rows) - self.B[:, :self.size] @ self._row_coordinates
            self._row_outside = np.linalg.norm(outside, axis=0)

    def row_coordinates(self):
        """``B^T rows`` for the basis as it is now."""
        have = self._row_coordinates.shape[0]
        if have < self.size:
            self._row_coordinates = np.vstack(
                [self._row_coordinates, inner(self.B[:, have:self.size], self.rows)])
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
        Q, condition = _orthonormal_columns(W, scale, scratch)
        if condition > _REORTHOGONALIZE and Q.shape[1]:
            # Q = W R^-1 is as far from orthogonal to the basis as W was, times the
            # condition of R: once more against the basis, then orthonormal again.
            Q = np.array(Q, order="F")
            remove_span(self.B[:, :p], Q, np.empty_like(Q))
            if self.null is not None:
                remove_span(self.null, Q, np.empty_like(Q))
            Q, _ = _orthonormal_columns(Q, 1.0, np.empty_like(Q))
        width = Q.shape[1]
        if width == 0 or p + width > self.capacity:
            self.exhausted = True
            return
        LQ = apply_pinv(self.laplacian, Q, orthogonal=self.null is not None)
        last = self.blocks[-1] if self.blocks else (p, p)
        # B^T L^+ Q = (L^+ B)^T Q couples only with the last block, in exact
        # arithmetic; what it leaves elsewhere enters the last block's E below.
        cross = np.zeros((p, width))
        if self.LB:
            cross[last[0]:last[1]] = self.LB[-1].T @ Q
        corner = Q.T @ LQ
        self.HL = np.block([[self.HL, cross], [cross.T, 0.5 * (corner + corner.T)]])
        self.B[:, p:p + width] = Q
        self.LB.append(LQ)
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
                # Column-major, as B: BLAS's products into it are faster (25 ms against
                # 46 ms for B[:, :588] C at 19k vertices, 28 columns).
                self._append(np.array(self.LB[-1], order="F"))

    def _recurrence_error(self, k, stop):
        """``E`` on block ``k``: ``L^+ B_k`` less its coefficients in ``H_L`` on the
        blocks from ``k - 1`` to column ``stop`` (where the recurrence puts them)."""
        start, end = self.blocks[k]
        lo = self.blocks[k - 1][0] if k > 0 else start
        # Into a column-major array, like B: twice as fast a product.
        E = np.empty(self.LB[k].shape, order="F")
        np.matmul(self.B[:, lo:stop], self.HL[lo:stop, start:end], out=E)
        return np.subtract(self.LB[k], E, out=E)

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
        theta, coefficients, shortfall = self._ritz_pairs(G, t, n_components, forced, tol)
        return (theta, coefficients) if shortfall <= 1.0 else None

    def _ritz_pairs(self, G, t, n_components, forced, tol):
        """:meth:`ritz`'s pairs and their shortfall, the largest residual bound over
        what it may be (``(None, None, inf)`` where the basis cannot hold them)."""
        tol = 1e-10 if tol == 0 else tol
        p = self.size
        B = self.B[:, :p]
        H = t * self.HL
        C = np.zeros((p, 0))
        outside = 0.0
        if isinstance(G, RowSelection):
            C, outside = G.coordinates(self)
            H += C @ C.T
        elif G is not None:
            G = project_out(self.null, G)
            C = inner(B, G)
            outside = float(np.linalg.norm(G - B @ C))
            H += C @ C.T
        Z = None
        if forced is not None:
            F = project_out(self.null, forced)
            size = np.linalg.norm(F)
            # Forced columns inside the constants (which the basis lies beside) leave
            # rounding here: no product with B, whose columns it could not pass.
            U = np.zeros((p, 0))
            if size > _INSIDE_RTOL:
                Fc = inner(B, F)
                if np.linalg.norm(F - B @ Fc) > _INSIDE_RTOL * max(1.0, size):
                    return None, None, np.inf
                U, singular, _ = np.linalg.svd(Fc, full_matrices=False)
                U = U[:, singular > 1e-10 * max(1.0, singular.max(initial=0.0))]
            if U.shape[1]:
                Z = scipy.linalg.qr(U, mode="full")[0][:, U.shape[1]:]
                H = Z.T @ H @ Z
        m = H.shape[0]
        if m < n_components + 1:
            return None, None, np.inf
        # Only the leading pairs. H is symmetric up to rounding (H_L is built so);
        # its lower half is read.
        theta, Y = leading_eigh(H, n_components)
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
        shortfall = float(np.max(bound / allowed))
        if self.verbose >= 2:
            print(f"[Krylov] {p} vectors, {n_components} pairs: largest residual bound "
                  f"{shortfall:.2g} x the tolerance", flush=True)
        return theta, coefficients, shortfall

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
            start, stop = self.blocks[-1]
            top = _complement_top(self.laplacian, None, 1.0, self.null,
                                  self.B[:, :self.size], LANCZOS_BLOCK,
                                  np.random.default_rng(self.size), coupled=stop - start)
            self._complement = (self.size, top)
        return _passes_last(t * self._complement[1], theta)

    def solve(self, G, t, n_components, forced=None, tol=0.0, *, dense=True):
        """Ritz pairs of one problem, growing the basis as needed; None if it cannot.

        Returns ``(values, vectors)`` like :func:`solve_dense`; with
        ``dense=False`` the vectors are an :class:`InBasis`.
        """
        if not self.blocks:
            return None  # the start block did not fit in the capacity
        width = max(self.blocks[-1][1] - self.blocks[-1][0], 1)
        self.extend(max(0, int(np.ceil((3 * n_components - self.size) / width))))
        step = max(1, int(np.ceil(n_components / width / 3)))
        tried = []  # (size, how far the residual bounds were from the tolerance)
        while True:
            # One BLAS pool: the dense eigenproblem on one thread beats both pools
            # contending.
            with one_blas_pool("numpy"):
                values, coefficients, shortfall = self._ritz_pairs(
                    G, t, n_components, forced, tol)
            if shortfall <= 1.0:
                if self.misses_pair(t, values):
                    return None
                vectors = InBasis(self, coefficients)
                return values, (vectors.dense() if dense else vectors)
            if self.exhausted:
                return None
            tried.append((self.size, shortfall))
            self.extend(max(step, _blocks_to_converge(tried, width)))


def _blocks_to_converge(tried, width):
    """Half the blocks that would bring the last shortfall to 1 at the rate of the last
    two tries (0 before two): the bounds fall faster than geometrically as a Krylov
    space grows, so half of it does not overshoot, and it saves the tries between."""
    if len(tried) < 2:
        return 0
    (size_0, shortfall_0), (size_1, shortfall_1) = tried[-2:]
    if not 1.0 < shortfall_1 < shortfall_0:
        return 0
    rate = np.log(shortfall_0 / shortfall_1) / (size_1 - size_0)  # per vector
    return int(np.ceil(0.5 * np.log(shortfall_1) / rate / width))


def _orthonormal_columns(W, scale, scratch):
    """An orthonormal basis of the columns of ``W`` (column-major) less those a
    pivoted QR finds below ``_DROP_RTOL * scale``, and the condition number of
    the kept part of ``W``.

    Cholesky QR twice where the block's smallest singular value is above that
    (every diagonal entry of a triangular ``R`` is at least it, so the pivoted QR
    would keep every column): two products, where Householder QR works column by
    column. The pivoted QR otherwise.
    """
    out = np.empty(W.shape, order="F")
    R = _cholesky_qr(W, out, scratch)
    if R is not None:
        singular = np.linalg.svd(R, compute_uv=False)
        if singular[-1] > _DROP_RTOL * scale:
            return out, singular[0] / singular[-1]
    Q, R, _ = scipy.linalg.qr(W, mode="economic", pivoting=True)
    # The pivoted diagonal does not grow: the kept columns lead (a view, column-major).
    diagonal = np.abs(np.diag(R))
    kept = np.count_nonzero(diagonal > _DROP_RTOL * scale)
    condition = diagonal[0] / diagonal[kept - 1] if kept else 1.0
    return Q[:, :kept], condition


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
