"""The pieces of a fit that RegularizedPCA and RegularizedPCACV share.

The data term in units that keep products of entries in range, the prior's
scale, the eigen solver of one fit, the fitted attributes set from
symmetric-frame eigenpairs, and the truncated model's noise variance and
log-likelihood.
"""

import contextlib
import time

import numpy as np

from . import _data, _operators, _solvers
from ._laplacian import path_laplacian
from ._operators import ConvergenceError


def _check_laplacian(laplacian, n_features):
    """The estimator's operator: ``laplacian``, or the chain over the features."""
    if laplacian is None:
        return path_laplacian(n_features)
    if laplacian.n_vertices != n_features:
        raise ValueError(
            f"X has n_features={n_features} columns but the laplacian has "
            f"{laplacian.n_vertices} vertices; expected one column per vertex."
        )
    return laplacian


def _prepare_scaled(X, laplacian, center):
    """Mean, data factor ``G``, total variance and prior scale of validated ``X``, in
    units that keep the products of entries in range.

    ``G``, the total variance and the prior scale are those of ``X * 2**k``
    (see :func:`skrpca._operators.power_of_two`); multiply the variances by
    ``2**(-2 k)`` for ``X``'s units. The mean is in ``X``'s units. A largest
    variance that is only the rounding of the mean (identical rows, see
    :func:`skrpca._data.is_rounding`) counts as none: ``G`` is then zero,
    as for a single row. Raise if the variance of ``X`` is outside
    the range of float64 numbers.
    """
    n_samples, n_features = X.shape
    # The largest magnitude in each column, which bounds the rounding of its mean.
    column_largest = (np.maximum(X.max(axis=0), -X.min(axis=0)).astype(np.float64)
                      if X.size else np.zeros(n_features))
    largest = float(column_largest.max(initial=0.0))
    k = _data.power_of_two(largest)
    # Scaled before anything is summed or subtracted; exact, so the mean is X's to the bit.
    scaled = np.ldexp(X.astype(np.float64, copy=False), k)
    mean = scaled.mean(axis=0) if center else np.zeros(n_features)
    scaled -= mean
    scaled *= np.sqrt(laplacian.mass) / np.sqrt(max(n_samples - 1, 1))
    # Column-major (a transposed view where X is row-major): the solvers' products
    # G^T V read it in the order BLAS wants, 2.5 times as fast at 655k vertices.
    G = np.asfortranarray(scaled.T)
    # With more rows than columns a fit uses G only through G G^T, whose factor from
    # its eigendecomposition has at most n_features columns (where the thin SVD of
    # 20,000 rows of 2,562 took six times as long as this at mu = 0).
    data_values, G = _data_spectrum(G)
    sigma_1 = float(data_values[0]) if data_values.size else 0.0
    total_variance = float(data_values.sum())
    if center and _data.is_rounding(sigma_1, np.ldexp(column_largest, k), laplacian.mass,
                                    n_samples, lambda: np.all(X == X[:1])):
        G[...] = 0.0
        sigma_1 = total_variance = 0.0
    _data.check_variance_range(total_variance, k)
    return np.ldexp(mean, -k), G, total_variance, _prior_scale(sigma_1, laplacian), k


def _prepare(X, laplacian, center):
    """Mean, data factor ``G``, total variance and prior scale of validated ``X``."""
    mean, G, total_variance, scale, k = _prepare_scaled(X, laplacian, center)
    G = np.ldexp(G, -k, out=G)
    _, total_variance, scale = _in_units(np.zeros(0), total_variance, scale, k)
    return mean, G, total_variance, scale


def _in_units(values, total_variance, scale, k):
    """The variances and prior scale of a fit on ``X * 2**k``, in the units of ``X``.

    With no sample variance there is nothing to scale: the prior scale is
    ``lambda_1`` alone and the variances are the prior's.
    """
    if total_variance == 0:
        return values, 0.0, scale
    return (np.ldexp(values, -2 * k), float(np.ldexp(total_variance, -2 * k)),
            float(np.ldexp(scale, -2 * k)))


def _prior_scale(sigma_1, laplacian):
    """``prior_scale_``: ``sigma_1 * lambda_1`` of a data term whose ``G G^T`` has
    largest eigenvalue ``sigma_1``; ``lambda_1`` alone where there is no variance,
    and 0 for a Laplacian with no ``lambda_1`` (no edges)."""
    lambda_1 = laplacian._lambda_1()
    if lambda_1 is None:
        return 0.0
    return float((sigma_1 if sigma_1 > 0 else 1.0) * lambda_1)


def _check_prior_weight(mu, scale):
    """Refuse a ``mu`` whose prior weight ``mu * scale`` (``scale`` the prior scale, in
    any units) is not a float64 number."""
    weight = float(mu) * float(scale)  # Python floats: inf on overflow, no warning
    if not np.isfinite(weight):
        raise ValueError(
            f"mu={mu:.3g} is too large for the scale of X: the prior's weight mu * "
            f"prior_scale_ = {mu:.3g} * {scale:.3g} is not a float64 number. Give a "
            "smaller mu (the basis tends to the Laplacian's eigenbasis as mu grows).")
    return weight


class _Log:
    """Stage timings of a fit, printed in scikit-learn's ``verbose`` style."""

    def __init__(self, name, verbose):
        self.name, self.verbose = name, verbose

    def __call__(self, message, level=1):
        if self.verbose >= level:
            print(f"[{self.name}] {message}", flush=True)

    @contextlib.contextmanager
    def stage(self, describe, level=1):
        tic = time.perf_counter()
        yield
        if self.verbose >= level:
            self(f"{describe()}: {time.perf_counter() - tic:.2f} s", level)

    def operator(self, laplacian):
        """Factor the operator and compute ``lambda_1``, saying what was cached."""
        for key, what, compute in (("factor", "factorization", laplacian._factor),
                                   ("lambda_1", "lambda_1", laplacian._lambda_1)):
            cached = key in laplacian._cache
            with self.stage(lambda: what + (" (cached on the Laplacian)" if cached else "")):
                compute()


def _single_fit_eig(laplacian, data, tol, rng, keep_constants, verbose=0):
    """The eigen solver of one fit: ``eig(solver, G, t, n, forced, asked=None)``;
    errors name ``asked`` (the solver the user chose, if another hands over to
    ``solver``) or ``solver``."""
    n_vertices = laplacian.n_vertices
    state = {}

    def eig(solver, G, t, n, forced, asked=None):
        asked = asked or solver
        n_forced = 0 if forced is None else forced.shape[1]
        if n == 0:
            return np.zeros(0), np.zeros((n_vertices, 0)), solver
        if solver == "dense" or (G is None and n >= n_vertices - n_forced):
            # (the completion at mu = 0 of a problem too small for ARPACK, too)
            return (*_solvers.solve_dense(laplacian, G, t, n, forced), "dense")
        if n >= n_vertices - n_forced:
            raise ValueError(
                f"solver={asked!r} computes fewer functions than the dimension of the "
                f"problem, {n_vertices - n_forced} (the vertices less {n_forced} fixed "
                f"ones: the constants kept, or the data span at mu = 0), and {n} were "
                "asked; use solver='dense' for a complete basis, or fewer components.")
        if solver == "krylov":
            if "basis" not in state:
                start = _solvers.krylov_start(laplacian, data, _solvers.N_RANDOM, rng)
                state["basis"] = _solvers.KrylovBasis(
                    laplacian, start, constants=keep_constants,
                    capacity=_solvers.krylov_capacity(n_vertices, n), verbose=verbose)
            result = state["basis"].solve(G, t, n, forced, tol)
            if result is not None:
                return (*result, "krylov")
        if solver in ("krylov", "lanczos"):  # krylov hands over to lanczos, then ARPACK
            result = _solvers.solve_lanczos(laplacian, G, t, n, forced, tol=tol,
                                            random_state=rng, verbose=verbose)
            if result is not None:
                return (*result, "lanczos")
        v0 = rng.uniform(-1, 1, n_vertices)
        try:
            return (*_solvers.solve_arpack(laplacian, G, t, n, forced, tol=tol, v0=v0,
                                           random_state=rng, verbose=verbose), "arpack")
        except ConvergenceError as exc:
            if asked == "arpack":
                raise
            raise ConvergenceError(
                f"solver={asked!r} could not hold these {n} functions (of a problem of "
                f"dimension {n_vertices - n_forced}) and handed them to ARPACK: {exc}"
            ) from exc

    return eig


def _dense_parts(solution):
    values, parts, used = solution
    return values, _solvers.stack(parts), used


def _set_fitted(estimator, laplacian, values, Q, ratio, mean, scale, n_samples, solver,
                total_variance, data=None):
    """Set the fitted attributes from symmetric-frame eigenpairs.

    ``data`` is the scaled data ``G`` of :func:`_prepare`, which the exact
    Gaussian of :meth:`RegularizedPCA.complete` needs (``None`` leaves only
    the truncated model to it).
    """
    estimator._data_factor = data
    components = _operators.flip_signs((Q / np.sqrt(laplacian.mass)[:, None]).T)
    estimator.components_ = components
    estimator.explained_variance_ = np.maximum(values, 0.0)
    estimator.explained_variance_ratio_ = np.clip(ratio, 0.0, None)
    estimator.mean_ = mean
    estimator.prior_scale_ = float(scale)
    # The prior's weight t = mu * scale as fitted: the model's methods read it, not
    # the parameter, which set_params may change after the fit.
    estimator._prior_weight = estimator.mu * float(scale)
    estimator.n_components_ = components.shape[0]
    estimator.n_samples_ = n_samples
    estimator.laplacian_ = laplacian
    estimator.solver_ = solver
    kept = estimator.mu > 0 and estimator.keep_constants
    estimator.n_constants_ = min(components.shape[0], laplacian.n_connected_components) if (
        kept) else 0
    estimator._total_variance = float(total_variance)
    estimator.left_out_variance_ = 0.0
    estimator.__dict__.pop("_noise_variance", None)


def _noise_variance(laplacian, t, total_variance, explained_variance):
    """Mean of the discarded eigenvalues of ``G G^T + t L^+``, from its trace
    ``total_variance + t trace(L^+)``."""
    n_features, n_components = laplacian.n_vertices, len(explained_variance)
    if n_components >= n_features:
        return 0.0
    trace = total_variance + (t * laplacian._pinv_trace() if t > 0 else 0.0)
    remainder = float(trace - np.sum(explained_variance))
    # What the sum of the kept eigenvalues can round by is none (a basis past the data
    # rank at mu = 0, whose remainder is 0, divided by the few dimensions left).
    if remainder <= 4 * max(n_components, 1) * np.finfo(float).eps * abs(trace):
        return 0.0
    return remainder / (n_features - n_components)


def _model_variances(explained_variance, noise):
    """The model's variances ``max(explained_variance, noise)`` and its noise, floored.

    The floor keeps the density proper: a kept constant with less sample
    variance than the remainder gets the remainder's, and a model with no
    remainder (``noise == 0``) gets ``eps`` times its largest variance.
    """
    largest = max(float(np.max(explained_variance, initial=0.0)), noise, np.finfo(float).tiny)
    noise = max(noise, np.finfo(float).eps * largest)
    return np.maximum(explained_variance, noise), noise


def _log_likelihood(squared, Z, variances, noise, laplacian, exponents=None):
    """Gaussian log-density of rows with ``||A^(1/2)(x - mean)||^2 = squared`` and
    coordinates ``Z`` along the components (``variances``), remainder ``noise``;
    of rows scaled by ``2**exponents`` (one per row) where those are given."""
    n_features = laplacian.n_vertices
    n_components = len(variances)
    # In units of the largest variance, so that neither a floored variance nor its
    # inverse leaves the range of float64 numbers, whatever the units of X.
    unit = max(float(np.max(variances, initial=0.0)), noise)
    variances, noise = variances / unit, noise / unit
    log_det = (np.sum(np.log(variances)) + (n_features - n_components) * np.log(noise)
               + n_features * np.log(unit))
    # Rows scaled to a largest entry near 1 are divided by the largest standard
    # deviation scaled likewise, into [0.5, 1): the quotient's squares stay in range,
    # and the power of two of each comes back at the end.
    k = 0 if exponents is None else _data.power_of_two(np.sqrt(unit))
    root = np.ldexp(np.sqrt(unit), k)
    mahalanobis = ((Z / root) ** 2) @ (1.0 / variances)
    if n_components < n_features:  # a complete basis leaves no remainder
        captured = np.einsum("ij,ij->i", Z, Z)
        mahalanobis += np.maximum(squared - captured, 0.0) / root**2 / noise
    if exponents is not None:
        with np.errstate(over="ignore"):  # inf: a row the model gives no density
            mahalanobis = np.ldexp(mahalanobis, -2 * (np.asarray(exponents) - k))
    return -0.5 * (n_features * np.log(2 * np.pi) + log_det + mahalanobis
                   - laplacian._log_mass_sum())


def _variance_ratio(Q, G, total_variance):
    """Fraction of the sample variance along each (symmetric-frame) column of ``Q``."""
    projected = G.T @ Q  # q^T G G^T q = ||G^T q||^2, one product over Q
    captured = np.einsum("ij,ij->j", projected, projected)
    if total_variance <= 0:
        return np.zeros_like(captured)
    return captured / total_variance


def _data_spectrum(G):
    """``(values, F)``: the eigenvalues of ``G G^T`` (descending, clipped at 0), from
    the smaller Gram, and the factor a fit works on, ``F F^T = G G^T``: ``G`` itself
    where it has no more columns than rows, else the numerically nonzero part of the
    eigendecomposition (orthogonal columns, column-major)."""
    if G.shape[1] <= G.shape[0]:
        return np.clip(np.linalg.eigvalsh(G.T @ G)[::-1], 0.0, None), G
    values, vectors = np.linalg.eigh(G @ G.T)
    _, factor = _data._factor(values, vectors, G.shape[1], G.shape[0])
    return np.clip(values[::-1], 0.0, None), np.asfortranarray(factor)
