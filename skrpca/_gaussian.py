"""The exact Gaussian of the regularized covariance, conditioned by sparse solves.

The covariance whose eigenfunctions the estimator computes is, on function
values,

    Sigma = C + t W^+,    C = U U^T,    t = mu * prior_scale_,

with ``U = Xc^T / sqrt(max(n_samples - 1, 1))`` (``n_features x n_samples``)
and ``W^+`` the pseudo-inverse of the stiffness in the ``A`` inner product.
The locally constant functions (the null space of ``W``) get a flat prior:
the limit of a prior variance ``1/eps`` as ``eps -> 0``. Written as a
generative model, a function is

    x = mean + U a + g,    a ~ N(0, I),    p(g) ~ exp(-g^T W g / (2 t)),

so the precision of ``x`` is the sparse ``W / t`` less a rank-``n_samples``
term (Woodbury):

    Sigma^-1 = W/t - (W/t) U (I + U^T W U / t)^-1 U^T (W/t).

Conditioning on observed entries ``o`` (``m`` the missing ones) never forms
an ``n x n`` array. For a fixed ``a`` the missing part of ``g`` is the
harmonic extension of its observed part, ``g_m = -W_mm^-1 W_mo g_o``, with
covariance ``t W_mm^-1``; ``a`` has the posterior precision ``I + Q / t``
with ``Q = E^T W E``, ``E`` the harmonic extension of ``U_o``. Hence

    x_m = mean_m + R_m + (U - E)_m a_hat,      a_hat = (t I + Q)^-1 E^T W R,
    Cov(x_m) = t W_mm^-1 + (U - E)_m [t (t I + Q)^-1] (U - E)_m^T,

with ``R`` the harmonic extension of the observed residual ``x_o - mean_o``:
one sparse factorization of ``W_mm`` and ``n_samples + n_rows`` solves per
pattern of missing entries. With observation noise of variance ``s2`` on
each observed entry the same form holds with ``W_mm`` replaced by ``W + t D``
over all the vertices (``D = diag(1/s2)`` on the observed ones), ``E`` and
``R`` the smoothed fits ``(W + t D)^-1 t D (.)_o`` and ``Q`` the matching
energy (see :func:`condition`).

Only the connected pieces with an observed entry take part; the others are
left out (their constants have an unbounded posterior variance).

:func:`complete_exact` conditions each pattern of missing entries of a set of
rows this way; :func:`complete_truncated` conditions the truncated model of
``RegularizedPCA.score``, ``P diag(v) P^T + noise (A^-1 - P P^T)``, instead.
"""

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ._data import power_of_two
from ._operators import NOT_PSD

__all__ = ["Posterior", "complete_exact", "complete_truncated", "condition",
           "live_vertices", "patterns"]

# Up to this many unknowns the diagonal of the sparse part of the posterior covariance
# is computed exactly, by solves against blocks of identity columns; past it, from
# posterior draws (see ``Posterior.variance``).
EXACT_VARIANCE_MAX = 20_000
# Width of the blocks of identity columns, and number of draws of the estimate.
VARIANCE_BLOCK = 256
VARIANCE_DRAWS = 200
# Up to this many observed vertices the mean alone is extended from them with the
# operator's factorization of all of W (``green_extension``): that many solves, and no
# factorization of the missing block.
GREEN_MAX_OBSERVED = 100


def live_vertices(labels, observed):
    """Vertices whose connected piece (``labels``) has at least one ``observed`` entry."""
    count = int(labels.max()) + 1 if labels.size else 0
    seen = np.bincount(labels[observed], minlength=count) > 0
    return seen[labels]


class _SparseFactor:
    """Cholesky factorization (CHOLMOD, through cholespy) of a sparse positive definite matrix."""

    def __init__(self, matrix):
        from cholespy import CholeskySolverD, MatrixType

        coo = scipy.sparse.coo_matrix(matrix)
        self.matrix = matrix
        self.n = matrix.shape[0]
        try:
            self._solver = CholeskySolverD(
                self.n, np.ascontiguousarray(coo.row, dtype=np.int32),
                np.ascontiguousarray(coo.col, dtype=np.int32),
                np.ascontiguousarray(coo.data, dtype=np.float64), MatrixType.COO)
        except ValueError:
            raise ValueError(NOT_PSD) from None

    def solve(self, rhs):
        rhs = np.array(rhs, dtype=np.float64, order="C")
        out = np.empty_like(rhs)
        if rhs.size:
            self._solver.solve(rhs, out)
        return out

    def inverse_diagonal(self):
        """``diag(matrix^-1)``, exactly, from solves against blocks of identity columns."""
        diagonal = np.empty(self.n)
        for start in range(0, self.n, VARIANCE_BLOCK):
            stop = min(start + VARIANCE_BLOCK, self.n)
            block = np.zeros((self.n, stop - start))
            block[np.arange(start, stop), np.arange(stop - start)] = 1.0
            solved = self.solve(block)
            diagonal[start:stop] = solved[np.arange(start, stop), np.arange(stop - start)]
        return diagonal

    def draw(self, n_draws, rng):
        """``n_draws`` columns ``N(0, matrix^-1)``.

        From the ``L D L^T`` factorization of the symmetrically permuted
        matrix (SuperLU with no pivoting off the diagonal, which a positive
        definite matrix allows): ``L^-T D^-1/2 z`` is ``U^-1 (D^1/2 z)``.
        """
        if "_upper" not in self.__dict__:
            lu = scipy.sparse.linalg.splu(
                scipy.sparse.csc_matrix(self.matrix), permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0, options={"SymmetricMode": True})
            if not np.array_equal(lu.perm_r, lu.perm_c):  # pragma: no cover - SPD input
                raise RuntimeError("the symmetric factorization pivoted off the diagonal.")
            self._upper, self._order = lu.U.tocsr(), lu.perm_c
        z = rng.standard_normal((self.n, n_draws)) * np.sqrt(self._upper.diagonal())[:, None]
        solved = scipy.sparse.linalg.spsolve_triangular(self._upper, z, lower=False,
                                                        unit_diagonal=False)
        return solved[self._order]


class Posterior:
    """The Gaussian of the unknown entries of rows sharing one pattern of observed entries.

    Built by :func:`condition`. ``unknown`` indexes the vertices estimated
    (the missing vertices of the pieces with an observation; all the
    vertices of those pieces when the observations are noisy); ``mean`` is
    ``(n_rows, n_unknown)``, the deviation from the model mean.
    """

    def __init__(self, unknown, mean, factor, t, spread, weights):
        self.unknown = unknown
        self.mean = mean
        self._factor = factor
        self._t = t
        self._spread = spread      # (U - E) on the unknowns
        self._weights = weights    # symmetric square root of t (t I + Q)^-1

    def _check_covariance(self):
        if self._factor is False:
            raise RuntimeError("this posterior was computed for its mean only.")

    def variance(self, rng=None):
        """The posterior variance of each unknown entry.

        ``t diag(B^-1)`` (``B`` the sparse block) plus the low-rank term,
        exactly; past ``EXACT_VARIANCE_MAX`` unknowns the first term is
        the mean square of ``VARIANCE_DRAWS`` exact draws, an unbiased
        estimate with a relative standard deviation of
        ``sqrt(2 / VARIANCE_DRAWS)`` (10%) on each variance.
        """
        self._check_covariance()
        low_rank = self._spread @ self._weights
        variance = np.einsum("ij,ij->i", low_rank, low_rank)
        if self._t > 0 and self._factor:
            if self._factor.n <= EXACT_VARIANCE_MAX:
                sparse = self._factor.inverse_diagonal()
            else:
                draws = self._factor.draw(VARIANCE_DRAWS, np.random.default_rng(rng))
                sparse = np.mean(draws**2, axis=1)
            variance += self._t * sparse
        return variance

    def sample(self, n_draws, rng):
        """``(n_draws, n_rows, n_unknown)`` draws of the deviation from the model mean."""
        self._check_covariance()
        n_rows, n_unknown = self.mean.shape
        k = self._weights.shape[1]
        out = np.empty((n_draws, n_rows, n_unknown))
        for row in range(n_rows):
            z = rng.standard_normal((k, n_draws))
            noise = self._spread @ (self._weights @ z)
            if self._t > 0 and self._factor:
                noise += np.sqrt(self._t) * self._factor.draw(n_draws, rng)
            out[:, row, :] = self.mean[row] + noise.T
        return out


def green_extension(pinned, indicators, observed, values):
    """Harmonic extension of ``values`` (given on ``observed``) by the factor of all of ``W``.

    For few observed vertices: with ``Z`` the solve of the pinned factor
    (``W Z b = b`` for ``b`` summing to zero on each piece), the extension is
    ``z = Z E_o lam + N c`` with ``z_o = values`` and ``N_o^T lam = 0``, a
    bordered system of size ``n_observed + n_pieces`` built from
    ``n_observed`` solves; ``W z = E_o lam``, so ``lam`` is ``(W z)_o``.

    Returns the extension ``(n, n_columns)`` and ``lam``.
    """
    n, n_pieces = indicators.shape
    o = np.flatnonzero(observed)
    unit = np.zeros((n, len(o)))
    unit[o, np.arange(len(o))] = 1.0
    green = pinned.solve(unit)
    N_o = indicators[o]
    bordered = np.block([[green[o], N_o], [N_o.T, np.zeros((n_pieces, n_pieces))]])
    rhs = np.vstack([values, np.zeros((n_pieces, values.shape[1]))])
    solution = scipy.linalg.solve(0.5 * (bordered + bordered.T), rhs, assume_a="sym")
    lam, c = solution[:len(o)], solution[len(o):]
    return green @ lam + indicators @ c, lam


def condition(stiffness, U, t, observed, residuals, noise=None, pinned=None,
              indicators=None):
    """The posterior of the unknown entries given observed residuals.

    Parameters
    ----------
    stiffness : scipy.sparse.csr_matrix of shape (n, n)
        ``W``, restricted to the pieces with an observation.
    U : ndarray of shape (n, k)
        The data factor, ``C = U U^T``.
    t : float
        The prior's weight, ``>= 0``.
    observed : ndarray of bool, shape (n,)
    residuals : ndarray of shape (n_rows, n_observed)
        ``x_o - mean_o`` of each row.
    noise : None or ndarray of shape (n_observed,)
        Variance of the observation noise of each observed entry; ``None``
        for exact observations (the caller checks it against ``t`` with
        :func:`_check_noise`). At ``t = 0`` it needs ``indicators`` (see
        :func:`_noisy_data_span`).
    pinned : PinnedFactor or None
        The factorization of all of ``W``, to extend from few observed
        vertices (:func:`green_extension`) instead of factoring the missing
        block; with ``indicators``, the indicator functions of the pieces
        (0 and 1, n x n_pieces). The posterior then gives the mean only.

    Returns
    -------
    Posterior
    """
    n, k = U.shape
    o = np.flatnonzero(observed)
    U_o = U[o]
    r = residuals.T  # (n_observed, n_rows)
    if noise is not None and t == 0:
        return _noisy_data_span(U, indicators, observed, r, noise)
    if pinned is not None:
        unknown = np.flatnonzero(~observed)
        extension, lam = green_extension(pinned, indicators, observed, np.hstack([U_o, r]))
        Q = U_o.T @ lam[:, :k]
        b = U_o.T @ lam[:, k:]
        spread = U[unknown] - extension[unknown, :k]
        deviation = extension[unknown, k:]
        factor = False  # the mean only
    elif noise is None:
        unknown = np.flatnonzero(~observed)
        W_mo = stiffness[unknown][:, o]
        block = stiffness[unknown][:, unknown]
        factor = _SparseFactor(block.tocsr()) if unknown.size else None
        if unknown.size:
            solved = -factor.solve(W_mo @ np.hstack([U_o, r]))
        else:
            solved = np.zeros((0, k + r.shape[1]))
        E_m, R_m = solved[:, :k], solved[:, k:]
        # (W E) vanishes on the unknowns (E is harmonic there): E^T W E = U_o^T (W E)_o.
        W_om = stiffness[o][:, unknown]
        W_oo = stiffness[o][:, o]
        WE_o = W_oo @ U_o + W_om @ E_m
        WR_o = W_oo @ r + W_om @ R_m
        Q = U_o.T @ WE_o
        b = U_o.T @ WR_o
        spread = U[unknown] - E_m
        deviation = R_m
    else:
        unknown = np.arange(n)
        tD = np.zeros(n)
        tD[o] = t / noise
        block = (stiffness + scipy.sparse.diags(tD)).tocsr()
        factor = _SparseFactor(block)
        padded = np.zeros((n, k + r.shape[1]))
        padded[o] = np.hstack([U_o, r]) * (t / noise)[:, None]
        solved = factor.solve(padded)
        E, R = solved[:, :k], solved[:, k:]
        # v^T Pi w = E_v^T W E_w / t + (v - E_v)_o^T D (w - E_w)_o, times t. As
        # (W + t D) E_v = t D v_o, t D (v - E_v)_o is (W E_v)_o: formed so, not as the
        # difference v_o - E_v_o, whose rounding t / noise would magnify as the noise
        # goes to 0 (by 1e10 at noise = 1e-30 t).
        WE, WR = stiffness @ E, stiffness @ R
        shrink = (noise / t)[:, None]
        Q = E.T @ WE + WE[o].T @ (shrink * WE[o])
        b = E.T @ WR + WE[o].T @ (shrink * WR[o])
        spread = U - E
        deviation = R
    Q = 0.5 * (Q + Q.T)
    n_flat = 0
    if noise is None:
        values, vectors, n_flat = _energy_eigenpairs(Q, U_o, indicators, observed)
    else:
        values, vectors = scipy.linalg.eigh(Q)
    values = np.maximum(values, 0.0)
    projected = vectors.T @ b
    # b = E^T W R has no part along the flat directions (W E a = 0 there): what the
    # solves left there is rounding, which 1 / t would magnify.
    projected[:n_flat] = 0.0
    if t > 0:
        inverse = 1.0 / (t + values)
        weight = np.sqrt(t * inverse)
    else:
        # mu -> 0+: the pseudo-inverse of Q, and the prior left on its null space.
        cutoff = max(k, 1) * np.finfo(float).eps * max(values.max(initial=0.0), 1e-300)
        kept = values > cutoff
        inverse = np.where(kept, 1.0 / np.where(kept, values, 1.0), 0.0)
        weight = np.where(kept, 0.0, 1.0)
    coefficients = vectors @ (inverse[:, None] * projected)
    mean = (deviation + spread @ coefficients).T
    weights = vectors * weight
    return Posterior(unknown, mean, factor, t, spread, weights)


# The observations' precision t / noise may be as small as this times the largest
# diagonal entry of W: the factorization of W + t D then still resolves the
# constants' direction, on which only t D acts, above its rounding.
_NOISE_PRECISION_MIN = 1e-12


def _check_noise(stiffness, t, noise):
    """Refuse an observation noise the factorization of ``W + t D`` cannot resolve."""
    with np.errstate(over="ignore"):
        precision = t / noise
    diagonal = float(np.abs(stiffness.diagonal()).max(initial=0.0))
    if not np.all(np.isfinite(precision)):
        raise ValueError(
            f"noise_variance={float(noise.min()):.3g} is too small against the model's "
            f"prior weight t = mu * prior_scale_ = {t:.3g}: t / noise_variance is not a "
            "float64 number. Give noise_variance=0 for exact observations.")
    if diagonal > 0 and precision.min() < _NOISE_PRECISION_MIN * diagonal:
        raise ValueError(
            f"noise_variance={float(noise.max()):.3g} is too large against the model's "
            f"prior weight t = mu * prior_scale_ = {t:.3g}: the observations' precision "
            f"t / noise_variance = {float(precision.min()):.3g} is below the rounding "
            f"of the stiffness (largest diagonal entry {diagonal:.3g}), so they carry "
            "no information this computation can resolve. Give a noise_variance below "
            f"{t / (_NOISE_PRECISION_MIN * diagonal):.3g}.")


def _energy_eigenpairs(Q, U_o, indicators, observed):
    """Eigenpairs of ``Q = E^T W E``, its null space exactly.

    ``E a`` has no energy exactly where ``U_o a`` is constant on the observed
    vertices of each piece: there its harmonic extension is that constant.
    Those directions come from the small matrix ``[U_o, N_o]`` (``N`` the
    indicators of the pieces) and get the eigenvalue 0; ``Q`` is
    diagonalized on the rest. Returns the values, the vectors (the flat ones
    first) and the number of flat ones. Computed from ``Q`` alone they would be
    rounding, of the order of the solves' error, which ``1 / (t + value)``
    and the pseudo-inverse at ``t = 0`` would magnify (with one observed
    vertex ``Q`` is 0 and all of it is rounding).
    """
    k = Q.shape[0]
    if indicators is None:
        values, vectors = scipy.linalg.eigh(Q)
        return values, vectors, 0
    N_o = indicators[observed]
    N_o = N_o[:, N_o.any(axis=0)]
    # In units of U_o, so that the rank decision does not depend on those of X.
    scale = np.abs(U_o).max(initial=0.0)
    stacked = np.hstack([U_o / (scale if scale > 0 else 1.0), -N_o])
    if stacked.shape[0] < stacked.shape[1]:
        stacked = np.vstack([stacked, np.zeros((stacked.shape[1] - stacked.shape[0],
                                                stacked.shape[1]))])
    # The triangle of a QR first: the singular values and right vectors of a tall
    # matrix without its left vectors (one per observed vertex).
    triangle = scipy.linalg.qr(stacked, mode="r", check_finite=False)[0]
    _, singular, right = scipy.linalg.svd(triangle[:stacked.shape[1]], full_matrices=False)
    tol = max(stacked.shape) * np.finfo(float).eps * max(singular.max(initial=0.0), 1e-300)
    # Null vectors (a, c) of [U_o, -N_o]: U_o a = N_o c. Their a parts (N_o has
    # independent columns, so none is zero) span the flat directions.
    null = right[np.count_nonzero(singular > tol):].T[:k]
    flat = scipy.linalg.orth(null) if null.size else np.zeros((k, 0))
    rest = scipy.linalg.null_space(flat.T) if flat.shape[1] else np.eye(k)
    values, inner_vectors = scipy.linalg.eigh(rest.T @ Q @ rest) if rest.shape[1] else (
        np.zeros(0), np.zeros((0, 0)))
    return (np.concatenate([np.zeros(flat.shape[1]), values]),
            np.hstack([flat, rest @ inner_vectors]), flat.shape[1])


def _noisy_data_span(U, indicators, observed, r, noise):
    """The limit ``t -> 0`` with noisy observations: ``x = mean + U a + N c``.

    The smooth part shrinks to the locally constant functions ``N c`` (``c``
    flat), so the posterior is that of the coefficients ``(a, c)``, with
    prior precision ``diag(1, .., 1, 0, .., 0)`` and the observations'
    precision ``D = diag(1 / noise)``: a dense system of size
    ``n_samples + n_pieces``.
    """
    k = U.shape[1]
    basis = np.hstack([U, indicators])
    o = np.flatnonzero(observed)
    weighted = basis[o] / noise[:, None]
    precision = basis[o].T @ weighted
    precision[np.arange(k), np.arange(k)] += 1.0
    # Scaled to a unit diagonal: the data's coefficients have a precision of 1 and
    # more, the constants' that of their observations alone, n_observed / noise,
    # which is far from it for a very small or very large noise.
    scale = 1.0 / np.sqrt(np.diag(precision))
    scaled = scale[:, None] * precision * scale[None, :]
    values, vectors = scipy.linalg.eigh(0.5 * (scaled + scaled.T))
    values = np.maximum(values, np.finfo(float).eps * values.max(initial=0.0))
    vectors = scale[:, None] * vectors  # precision^-1 = vectors diag(1 / values) vectors^T
    coefficients = vectors @ ((vectors.T @ (weighted.T @ r)) / values[:, None])
    weights = vectors / np.sqrt(values)
    return Posterior(np.arange(len(basis)), (basis @ coefficients).T, None, 0.0, basis,
                     weights)


def patterns(missing):
    """``(pattern, rows)`` for each distinct row of the boolean ``missing``."""
    groups = {}
    for row, key in enumerate(np.packbits(missing, axis=1)):
        groups.setdefault(key.tobytes(), []).append(row)
    return [(missing[rows[0]], np.array(rows)) for rows in groups.values()]


def complete_exact(X, mean, laplacian, data_factor, t, *, return_std=False, n_draws=0,
                   rng=None, noise=0.0):
    """Conditional mean, standard deviation and draws of the rows of ``X`` under
    ``mean + N(0, C + t W^+)``, ``C = U U^T``.

    ``X`` (n_rows, n_vertices) has ``NaN`` where an entry is not observed;
    ``data_factor`` is ``A^(1/2) U`` (the symmetric frame, as a fit keeps
    it) and ``noise`` the variance of independent noise on each observed
    entry. Rows of one pattern share its factorization. A connected piece
    with no observed entry gets ``mean`` on it, and a standard deviation of
    ``inf``. Returns the completed rows
    (float64), their standard deviations (None without ``return_std``), the
    draws (n_draws, n_rows, n_vertices; None without ``n_draws``) and the
    number of rows with such a piece.
    """
    mass = laplacian.mass
    U = np.asarray(data_factor) / np.sqrt(mass)[:, None]
    stiffness = laplacian.stiffness.tocsr()
    if noise > 0 and t > 0:  # at t = 0 the observations alone fix the data span
        _check_noise(stiffness, t, np.array([noise]))
    # In units where U's largest entry is about 1 (a power of two: exact), in which
    # the prior weight t, of the order of the data's variance, neither underflows
    # nor overflows whatever the scale of X; the results are scaled back.
    k = power_of_two(float(np.max(np.abs(U), initial=0.0)))
    U = np.ldexp(U, k)
    with np.errstate(over="ignore"):
        scaled_noise = float(np.ldexp(noise, 2 * k))
    if not np.isfinite(scaled_noise):  # at t = 0, which _check_noise does not bound
        raise ValueError(
            f"noise_variance={noise:.3g} is too large for data of this scale: its ratio "
            f"to the square of the training rows' scale (about {float(np.ldexp(1.0, -k)):.3g}"
            ") is not a float64 number.")
    t, noise = float(np.ldexp(t, 2 * k)), scaled_noise
    n_pieces, labels = laplacian._components()
    # The pieces' indicators as 0 and 1, not A-normalized (1 / sqrt(area)): the
    # bordered systems and the test for directions with no energy are then in the
    # units of U and of the Green's function whatever the mesh's length unit.
    indicators = np.zeros((len(labels), n_pieces))
    indicators[np.arange(len(labels)), labels] = 1.0
    X64 = X.astype(np.float64, copy=False)
    completed = X64.copy()
    std = np.zeros_like(X64) if return_std else None
    draws = np.repeat(X64[np.newaxis], n_draws, axis=0) if n_draws else None
    n_dead = 0
    for pattern, rows in patterns(np.isnan(X64)):
        if not pattern.any() and noise == 0:
            continue
        observed = ~pattern
        live = live_vertices(labels, observed)
        dead = ~live
        if dead.any():
            n_dead += len(rows)
            completed[np.ix_(rows, dead)] = mean[dead]
            if std is not None:
                std[np.ix_(rows, dead)] = np.inf  # the flat prior of its level
            if draws is not None:
                draws[:, rows[:, None], dead] = mean[dead]
        if not live.any():
            continue
        residuals = np.ldexp(X64[np.ix_(rows, observed)] - mean[observed], k)
        pieces = np.flatnonzero(np.bincount(labels[observed], minlength=labels.max() + 1))
        if (noise == 0 and not return_std and not n_draws
                and np.count_nonzero(observed) <= GREEN_MAX_OBSERVED):
            # Few observed vertices: extend from them with the operator's own
            # factorization of W, instead of factoring the missing block.
            posterior = condition(
                stiffness, U, t, observed, residuals, pinned=laplacian._factor(),
                indicators=indicators[:, pieces])
            index = np.arange(len(labels))
            keep = live[posterior.unknown]
            posterior.unknown, posterior.mean = (posterior.unknown[keep],
                                                 posterior.mean[:, keep])
        else:
            index = np.flatnonzero(live)
            if not dead.any():
                sub_stiffness, sub_U = stiffness, U
            else:
                sub_stiffness, sub_U = stiffness[index][:, index], U[index]
            posterior = condition(
                sub_stiffness, sub_U, t, observed[index], residuals,
                noise=np.full(residuals.shape[1], noise) if noise > 0 else None,
                indicators=indicators[np.ix_(index, pieces)])
        unknown = index[posterior.unknown]
        completed[np.ix_(rows, unknown)] = mean[unknown] + np.ldexp(posterior.mean, -k)
        if return_std:
            std[np.ix_(rows, unknown)] = np.ldexp(
                np.sqrt(np.maximum(posterior.variance(rng=0), 0.0)), -k)
        if draws is not None:
            draws[:, rows[:, None], unknown] = mean[unknown] + np.ldexp(
                posterior.sample(n_draws, rng), -k)
    return completed, std, draws, n_dead


def complete_truncated(X, mean, components, variances, noise, mass, *, return_std=False):
    """Conditional mean and standard deviation of the rows of ``X`` under the
    truncated model ``mean + N(0, P diag(variances) P^T + noise (A^-1 - P P^T))``.

    ``components`` are the rows of ``P^T`` (A-orthonormal) and ``variances``
    at least ``noise`` (see ``_model_variances``). Returns float64 arrays; the
    standard deviation is 0 on observed entries.
    """
    X = X.astype(np.float64, copy=False)
    # w = sqrt(variances - noise) u with u ~ N(0, I): a well-conditioned posterior.
    # Components with no variance beyond the noise (past the data's rank at mu = 0)
    # carry none of u.
    spread = variances - noise
    PS = components[spread > 0].T * np.sqrt(spread[spread > 0])
    completed = X.copy()
    std = np.zeros_like(X)
    for pattern, rows in patterns(np.isnan(X)):
        if not pattern.any():
            continue
        observed = ~pattern
        residual = X[np.ix_(rows, observed)] - mean[observed]
        PS_o, PS_m = PS[observed], PS[pattern]
        if np.count_nonzero(observed) < PS.shape[1]:
            # Fewer observed entries than components: the conditional in their own
            # space, Sigma_oo = P_o S^2 P_o^T + noise A_o^-1, whose conditioning does
            # not depend on the noise (where the remainder has next to none,
            # I + S P_o^T D_o P_o S would have a condition number of 1 / noise).
            S_oo = PS_o @ PS_o.T
            S_oo[np.diag_indices_from(S_oo)] += noise / mass[observed]
            factor = scipy.linalg.cho_factor(S_oo)
            gain = scipy.linalg.cho_solve(factor, PS_o)  # Sigma_oo^-1 P_o S
            u = gain.T @ residual.T
            if return_std:
                posterior = np.eye(PS.shape[1]) - PS_o.T @ gain  # Cov(u | x_o)
                posterior = 0.5 * (posterior + posterior.T)
                variance = np.einsum("ij,ij->i", PS_m @ posterior, PS_m)
        else:
            B = PS_o * (mass[observed] / noise)[:, None]  # D_o^-1 P_o S
            K = np.eye(PS.shape[1]) + PS_o.T @ B
            factor = scipy.linalg.cho_factor(K)
            u = scipy.linalg.cho_solve(factor, B.T @ residual.T)
            if return_std:
                spread = scipy.linalg.cho_solve(factor, PS_m.T)
                variance = np.einsum("ij,ji->i", PS_m, spread)
        completed[np.ix_(rows, pattern)] = mean[pattern] + (PS_m @ u).T
        if return_std:
            variance += noise / mass[pattern]
            std[np.ix_(rows, pattern)] = np.sqrt(np.maximum(variance, 0.0))
    return completed, std
