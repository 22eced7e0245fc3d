"""The RegularizedPCA estimator."""

import contextlib
import time
from numbers import Integral, Real

import numpy as np
import scipy.linalg
from scipy.sparse.linalg import LinearOperator
from sklearn.base import (
    BaseEstimator,
    ClassNamePrefixFeaturesOutMixin,
    TransformerMixin,
    _fit_context,
)
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval, RealNotInt, StrOptions
from sklearn.utils.validation import check_array, check_is_fitted, validate_data

from . import _operators, _solvers, _validation
from ._laplacian import Laplacian, path_laplacian

__all__ = ["RegularizedPCA"]


class RegularizedPCA(ClassNamePrefixFeaturesOutMixin, TransformerMixin, BaseEstimator):
    """Principal component analysis regularized by the Laplace-Beltrami operator.

    Each row of ``X`` is one function sampled on the vertices of a surface
    (a mesh or a point cloud), so ``n_features`` is the number of vertices.
    The estimator finds the ``A``-orthonormal basis ``P`` (rows of
    ``components_``) that maximizes

        trace(P^T A (C + mu * s * W^+) A P)    subject to    P^T A P = I,

    where ``C`` is the sample covariance of the rows of ``X``, ``W`` and
    ``A = diag(mass)`` are the stiffness and lumped mass of ``laplacian``,
    ``W^+`` is the pseudo-inverse of ``W`` in the ``A`` inner product and
    ``s = prior_scale_`` makes ``mu`` dimensionless. ``mu = 0`` is
    ``A``-weighted PCA; as ``mu`` grows the basis tends to the leading
    eigenfunctions of the Laplace-Beltrami operator, which represent any
    smooth function; in between it represents both what the samples show
    and smooth departures from them (Aflalo & Kimmel, 2017).

    Read more in the :doc:`user guide </guide>`.

    Parameters
    ----------
    n_components : int, float or None, default=None
        Number of components to keep.

        - ``None``: ``min(n_samples, n_features)``, as in
          :class:`sklearn.decomposition.PCA`.
        - int in ``[1, n_features]``: may exceed ``n_samples`` when
          ``mu > 0`` (the prior supplies the extra directions).
        - float in ``(0, 1)``: the smallest number of components whose span
          holds that fraction of the sample variance (the cumulative sum of
          ``explained_variance_ratio_``). At ``mu = 0`` this is PCA's rule.

    mu : float, default=0.01
        Weight of the smoothness prior, dimensionless (see ``prior_scale_``):
        at ``mu = 1`` the smoothest prior direction weighs as much as the
        strongest data direction. On pose sets the error of new shapes is
        flat for ``mu <= 0.01`` and rises past ``0.1``, hence the default;
        noisy samples of smooth fields want more (the prior denoises them).
        Choose it by cross-validation: :class:`RegularizedPCACV` with its
        default score, the poses as groups; see the user guide.

    laplacian : Laplacian or None, default=None
        The operator of the surface the rows of ``X`` live on, with
        ``n_vertices == n_features``. ``None`` uses
        ``path_laplacian(n_features)``, the chain over ordered features,
        built at fit time (so a default instance fits any ``X``).

    center : bool, default=True
        Subtract the column mean before computing the covariance. For
        coordinate functions of shapes (rows x, y, z of each pose), use
        ``center=False``: a column mean would mix x with y.

    keep_constants : bool, default=True
        For ``mu > 0``, put the locally constant functions (one per
        connected component, the null space of ``W``) first in the basis
        and solve for the remaining components on their ``A``-orthogonal
        complement. This is the limit of the proper prior ``(W + eps A)^-1``
        as ``eps -> 0``, in which the constants have unbounded prior variance
        and are ranked by the sample variance they hold: on a surface in
        several pieces the kept constants are the leading eigenvectors of
        the covariance restricted to the locally constant functions
        (combinations of the pieces' indicators). It makes large ``mu`` give
        exactly the leading
        Laplace-Beltrami eigenfunctions, constant included. ``False`` uses
        the pseudo-inverse as written in the paper: the constants get zero
        prior variance, and at large ``mu`` translations of the samples can
        no longer be represented.

    whiten : bool, default=False
        Divide the transformed coordinates by ``sqrt(explained_variance_)``
        (and multiply back in ``inverse_transform``). Components with zero
        explained variance are left unscaled.

    solver : {"auto", "dense", "lanczos", "arpack", "krylov"}, default="auto"
        - ``"dense"``: a symmetric dense eigendecomposition
          (:func:`scipy.linalg.eigh`) in the ``A^(1/2)`` frame; exact, but
          ``O(n_features^3)`` time and ``O(n_features^2)`` memory.
        - ``"lanczos"``: block Lanczos with full reorthogonalization on the
          operator ``G G^T + t L^+``, applied matrix-free with one sparse
          Cholesky factorization of the stiffness, cached on the Laplacian:
          each step is one solve with a block of up to 4 right-hand sides,
          and up to four blocks at a time are orthogonalized against the
          basis by matrix products. Each
          pair is accepted only if a bound on its true residual meets
          ``tol * sigma + 1e-13 * sigma_max`` (``tol=0`` meaning
          ``1e-12``); ARPACK takes over if that fails within
          ``max(6 n_components, n_components + 40 * block)`` vectors. A few
          steps from a fresh random block then look for a pair the Krylov
          space missed (an eigenvalue repeated more often than the block is
          wide, as on a round sphere); if one is found, the solve starts
          again with blocks twice as wide. Memory
          ``O(nnz(factor) + n_features * 3 n_components)``; the
          pseudo-inverse is never formed.
        - ``"arpack"``: implicitly restarted Lanczos (ARPACK) on the same
          operator, one single-vector solve per iteration.
        - ``"krylov"``: Rayleigh-Ritz in the block Krylov space
          ``span{S, L^+ S, (L^+)^2 S, ...}`` of the span ``S`` of this
          fit's data and a few random functions, with each pair accepted on
          the same kind of bound (``tol=0`` meaning ``1e-10``); ARPACK takes
          over if that fails within ``max(8 n_components, 800)`` vectors.
          The same space serves every ``mu``, which is what
          :class:`RegularizedPCACV` uses; for one fit it is slower than
          ``"lanczos"``.
        - ``"auto"``: ``"dense"`` up to 1000 vertices or when
          ``n_components`` is at least a third of ``n_features``, otherwise
          ``"lanczos"``; decided from the shape of the problem alone.

        A fit depends only on the parameters and ``X``: nothing is kept
        between fits but the operator's own factorization and spectrum
        bounds, on the ``Laplacian``.
        All agree to the tolerance; ``solver_`` tells which ran. ARPACK's
        failure to converge raises :class:`~skrpca.ConvergenceError`.

    tol : float, default=0.0
        Relative tolerance of the iterative solvers: ARPACK's on the Ritz
        values (``0`` means machine precision), ``"lanczos"``'s and
        ``"krylov"``'s on the residuals (``0`` means ``1e-12`` and
        ``1e-10``). Ignored by ``"dense"``.

    random_state : int, RandomState instance or None, default=None
        Seeds the start block of ``"lanczos"``, the start vector of ARPACK
        and the random functions of ``"krylov"``. Pass an int for
        reproducible output across calls.

    verbose : int, default=0
        0 prints nothing; 1 prints each stage of a fit with its time (the
        factorization, ``lambda_1``, the eigen solve); 2 also the progress of
        the iterative solvers (basis sizes, residual checks and stage times
        of ``"lanczos"`` and ``"krylov"``, operator applications of ARPACK).

    Attributes
    ----------
    components_ : ndarray of shape (``n_components_``, n_features)
        The basis, one function per row, ``A``-orthonormal:
        ``components_ @ (mass[:, None] * components_.T)`` is the identity.
        The entry of largest magnitude of each row is positive (of entries
        tied in magnitude to 1e-6, the first).

    explained_variance_ : ndarray of shape (``n_components_``,)
        For the ``n_constants_`` kept constants (first): the sample
        variance along them, in decreasing order (their prior variance is
        unbounded). For the others: the eigenvalues ``sigma`` of the
        problem, in decreasing order, i.e. the sample variance plus
        ``mu * s`` times the prior variance along each component. So the
        whole array is not sorted when constants are kept: a scree plot or
        a cumulative sum of ``explained_variance_ratio_`` should start after
        ``n_constants_``, or sort.

    n_constants_ : int
        Number of leading components that are kept constants:
        ``min(n_components_, n_connected_components)`` when
        ``keep_constants`` and ``mu > 0``, else 0.

    explained_variance_ratio_ : ndarray of shape (``n_components_``,)
        Fraction of the total sample variance (``trace(A C)``) that lies
        along each component; at ``mu = 0`` it is PCA's ratio. Zero if the
        samples have no variance.

    mean_ : ndarray of shape (n_features,)
        Column mean of the training data, zeros if ``center=False``.

    prior_scale_ : float
        The scale ``s = sigma_1 * lambda_1``, with ``sigma_1`` the largest
        eigenvalue of ``A^(1/2) C A^(1/2)`` and ``lambda_1`` the smallest
        nonzero eigenvalue of ``W v = lambda A v``. When the samples have no
        variance (one sample with ``center=True``, or identical samples)
        ``sigma_1`` is taken as 1, so the prior alone shapes the basis; when
        ``W`` is zero (every vertex its own component) ``lambda_1`` is taken
        as 1 and the prior is zero.

    noise_variance_ : float
        Variance of the isotropic remainder of the Gaussian model (see
        Notes), computed on first use.

    n_components_ : int
        Number of components.

    n_samples_ : int
        Number of training samples.

    laplacian_ : Laplacian
        The operator used (``laplacian``, or the path Laplacian built at fit
        time).

    solver_ : str
        The solver that ran: ``"dense"``, ``"lanczos"``, ``"arpack"`` or
        ``"krylov"``; at ``mu = 0``, ``"svd"`` (the thin SVD of the data), or
        ``"svd+"`` and one of those when components past the data rank were
        computed.

    n_features_in_ : int
        Number of features seen during fit.

    feature_names_in_ : ndarray of shape (``n_features_in_``,)
        Names of features seen during fit, when ``X`` has string column
        names.

    See Also
    --------
    sklearn.decomposition.PCA : The unregularized Euclidean case.
    Laplacian : The operator type.
    cotangent_laplacian : Build ``laplacian`` from a triangle mesh.
    knn_laplacian : Build ``laplacian`` from a point cloud.

    Notes
    -----
    **Exact problem.** With ``Xc = X - mean_``,
    ``C = Xc^T Xc / max(n_samples - 1, 1)`` and
    ``W^+ = A^(-1/2) (A^(-1/2) W A^(-1/2))^+ A^(-1/2)``, the components solve
    ``A (C + mu s W^+) A p = sigma A p``. In the frame ``q = A^(1/2) p`` this
    is the symmetric problem ``(A^(1/2) C A^(1/2) + mu s L^+) q = sigma q``
    with ``L = A^(-1/2) W A^(-1/2)``, which both solvers solve.

    **mu = 0.** The prior vanishes and the estimator is ``A``-weighted PCA;
    with unit mass (``path_laplacian``) it equals
    :class:`sklearn.decomposition.PCA` up to the signs of the components.
    Components past the rank ``r`` of the data have no sample variance, so
    any completion would be optimal; the estimator takes the limit
    ``mu -> 0+``: the leading eigenfunctions of the prior restricted to the
    ``A``-orthogonal complement of the data span (for ``keep_constants``,
    the constants' part outside the data span first). Their
    ``explained_variance_`` is 0.

    **Transform.** ``transform(X) = (X - mean_) @ (mass[:, None] *
    components_.T)`` gives the coordinates ``P^T A (x - mean)``;
    ``inverse_transform(Z) = Z @ components_ + mean_`` maps back, so their
    composition is the ``A``-orthogonal projection ``P P^T A``.
    **The Gaussian model.** ``x ~ N(mean_, P diag(v) P^T + noise (A^-1 -
    P P^T))`` with ``P = components_.T``, ``v = max(explained_variance_,
    noise)`` and ``noise = noise_variance_``: probabilistic PCA built on the
    fitted basis, exactly Tipping & Bishop's at ``mu = 0``. ``score`` is its
    mean log-likelihood (so that grid searches maximize it with no scorer),
    ``complete`` its posterior mean given the observed entries, ``sample``
    draws from it. The reconstruction error is
    :func:`~skrpca.generalization_score`.

    **dtypes.** The eigenproblem is solved in float64; float32 input gives
    float32 output from ``transform`` and ``inverse_transform``.

    References
    ----------
    Y. Aflalo and R. Kimmel, "Regularized principal component analysis",
    Chinese Annals of Mathematics, Series B, 38(1), 2017, pp. 1-12.

    M. E. Tipping and C. M. Bishop, "Probabilistic principal component
    analysis", Journal of the Royal Statistical Society B, 61(3), 1999,
    pp. 611-622.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import RegularizedPCA
    >>> rng = np.random.default_rng(0)
    >>> t = np.linspace(0, 1, 50)
    >>> X = np.array([np.sin(2 * np.pi * (t - s)) for s in rng.uniform(size=6)])
    >>> rpca = RegularizedPCA(n_components=10, mu=0.1, random_state=0).fit(X)
    >>> rpca.components_.shape
    (10, 50)
    >>> bool(np.allclose(rpca.components_ @ rpca.components_.T, np.eye(10)))
    True
    >>> Z = rpca.transform(X)
    >>> bool(np.allclose(rpca.inverse_transform(Z), X, atol=1e-2))
    True
    """

    _parameter_constraints: dict = {
        "n_components": [
            Interval(Integral, 1, None, closed="left"),
            Interval(RealNotInt, 0, 1, closed="neither"),
            None,
        ],
        "mu": [Interval(Real, 0, None, closed="left")],
        "laplacian": [Laplacian, None],
        "center": ["boolean"],
        "keep_constants": ["boolean"],
        "whiten": ["boolean"],
        "solver": [StrOptions({"auto", "dense", "lanczos", "arpack", "krylov"})],
        "tol": [Interval(Real, 0, None, closed="left")],
        "random_state": ["random_state"],
        "verbose": ["verbose"],
    }

    def __init__(
        self,
        n_components=None,
        *,
        mu=0.01,
        laplacian=None,
        center=True,
        keep_constants=True,
        whiten=False,
        solver="auto",
        tol=0.0,
        random_state=None,
        verbose=0,
    ):
        self.n_components = n_components
        self.mu = mu
        self.laplacian = laplacian
        self.center = center
        self.keep_constants = keep_constants
        self.whiten = whiten
        self.solver = solver
        self.tol = tol
        self.random_state = random_state
        self.verbose = verbose

    # --- fitting -----------------------------------------------------------------
    @_fit_context(prefer_skip_nested_validation=True)
    @_operators.in_sized_pools
    def fit(self, X, y=None):
        """Fit the basis to the samples in ``X``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            One function on the vertices per row.
        y : None
            Ignored.

        Returns
        -------
        self : RegularizedPCA
            The fitted estimator.
        """
        self._fit(X)
        return self

    @_fit_context(prefer_skip_nested_validation=True)
    @_operators.in_sized_pools
    def fit_transform(self, X, y=None):
        """Fit to ``X`` and return its coordinates in the basis.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            One function on the vertices per row.
        y : None
            Ignored.

        Returns
        -------
        X_new : ndarray of shape (n_samples, ``n_components_``)
            Coordinates ``P^T A (x - mean_)`` of each row.
        """
        X = self._fit(X)
        return self._coordinates(X)

    def _fit(self, X):
        X = validate_data(self, X, dtype=[np.float64, np.float32], reset=True)
        n_samples, n_features = X.shape
        laplacian = _check_laplacian(self.laplacian, n_features)
        n_wanted = self._check_n_components(n_samples, n_features)
        log = _Log(type(self).__name__, self.verbose)
        log.operator(laplacian)
        mean, G, total_variance, scale = _prepare(X, laplacian, self.center)
        t = self.mu * scale
        eig = _single_fit_eig(laplacian, G, self.tol,
                              check_random_state(self.random_state), self.keep_constants,
                              verbose=self.verbose)

        def solve(n):
            solver = _solvers.choose_solver(n_features, n, self.solver)
            return _solvers.solve_problem(
                laplacian, G, t, n, mu_zero=self.mu == 0,
                keep_constants=self.keep_constants, eig=lambda *a: eig(solver, *a),
                label=solver)

        with log.stage(lambda: f"eigen solve, {n_wanted} components ({used})"):
            values, Q, used = _dense_parts(solve(n_wanted))
        ratio = _variance_ratio(Q, G, total_variance)
        if isinstance(self.n_components, float):
            # Grow the basis until its span holds the requested fraction (or is complete).
            limit = n_features if self.solver in ("auto", "dense") else n_features - 1
            while (total_variance > 0 and ratio.sum() < self.n_components
                   and n_wanted < limit):
                n_wanted = min(limit, 2 * n_wanted)
                values, Q, used = _dense_parts(solve(n_wanted))
                ratio = _variance_ratio(Q, G, total_variance)
            n_keep = int(np.searchsorted(np.cumsum(ratio), self.n_components, side="right") + 1)
            n_keep = min(n_keep, len(values))
            values, Q, ratio = values[:n_keep], Q[:, :n_keep], ratio[:n_keep]
        _set_fitted(self, laplacian, values, Q, ratio, mean, scale, n_samples, used,
                    total_variance)
        return X

    def _check_n_components(self, n_samples, n_features):
        """The number of eigenpairs to compute."""
        if self.n_components is None:
            return min(n_samples, n_features)
        if isinstance(self.n_components, float):
            # A fraction of the variance: at mu = 0 the data span suffices; otherwise a
            # first guess, grown by the caller until the fraction is reached.
            if self.mu == 0:
                return min(n_samples, n_features)
            return min(n_features - 1, max(2 * n_samples, 10)) if n_features > 1 else 1
        if self.n_components > n_features:
            raise ValueError(
                f"n_components={self.n_components} must be between 1 and "
                f"n_features={n_features}."
            )
        return self.n_components

    # --- transforming --------------------------------------------------------------
    def _coordinates(self, X):
        """Coordinates of validated ``X`` (float64 math, X's dtype out)."""
        weights = self.laplacian_.mass[:, None] * self.components_.T
        Z = (X.astype(np.float64, copy=False) - self.mean_) @ weights
        if self.whiten:
            Z /= self._whitening_scale()
        return Z.astype(X.dtype, copy=False)

    def _whitening_scale(self):
        scale = np.sqrt(self.explained_variance_)
        scale[scale == 0] = 1.0
        return scale

    def transform(self, X):
        """Coordinates of ``X`` in the basis: ``(X - mean_) @ (mass[:, None] * components_.T)``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions on the vertices, one per row.

        Returns
        -------
        X_new : ndarray of shape (n_samples, ``n_components_``)
            Coordinates ``P^T A (x - mean_)``, divided by
            ``sqrt(explained_variance_)`` if ``whiten``.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=[np.float64, np.float32], reset=False)
        return self._coordinates(X)

    def inverse_transform(self, X):
        """Functions with the given coordinates: ``X @ components_ + mean_``.

        Parameters
        ----------
        X : array-like of shape (n_samples, ``n_components_``)
            Coordinates, as returned by :meth:`transform`.

        Returns
        -------
        X_original : ndarray of shape (n_samples, n_features)
            The functions. ``inverse_transform(transform(X))`` is the
            ``A``-orthogonal projection of ``X - mean_`` onto the span of the
            components, plus ``mean_``.
        """
        check_is_fitted(self)
        Z = check_array(X, dtype=[np.float64, np.float32])
        if Z.shape[1] != self.n_components_:
            raise ValueError(
                f"X has {Z.shape[1]} columns but the model has n_components_="
                f"{self.n_components_}; expected coordinates from transform."
            )
        coordinates = Z.astype(np.float64, copy=False)
        if self.whiten:
            coordinates = coordinates * self._whitening_scale()
        return (coordinates @ self.components_ + self.mean_).astype(Z.dtype, copy=False)

    # --- the Gaussian model ------------------------------------------------------------
    @property
    def noise_variance_(self):
        """Variance of the isotropic remainder of the model, in the ``A`` inner product.

        The mean of the discarded eigenvalues of the regularized covariance,
        ``(trace(A^(1/2) (C + mu s W^+) A^(1/2)) - sum(explained_variance_))
        / (n_features - n_components_)``; 0 when the basis is complete. At
        ``mu = 0`` it is Tipping & Bishop's estimate. ``trace(W^+)`` (in the
        ``A`` inner product) is computed once per Laplacian, on first use:
        exactly up to 1000 vertices, else from the leading eigenvalues and a
        Hutchinson estimate of the rest.
        """
        check_is_fitted(self)
        cached = self.__dict__.get("_noise_variance")
        if cached is None:
            cached = _noise_variance(self.laplacian_, self.mu * self.prior_scale_,
                                     self._total_variance, self.explained_variance_)
            self._noise_variance = cached
        return cached

    def _model_variances(self):
        """Variances of the model along the components and of the remainder, floored."""
        return _model_variances(self.explained_variance_, self.noise_variance_)

    def get_covariance(self):
        """The model's covariance, a dense ``(n_features, n_features)`` array.

        ``P diag(v) P^T + noise (A^-1 - P P^T)``, with ``P = components_.T``,
        ``v = max(explained_variance_, noise_variance_)`` and ``A^-1 =
        diag(1 / mass)``. For large meshes use :meth:`covariance_operator`.

        Returns
        -------
        cov : ndarray of shape (n_features, n_features)
        """
        variances, noise = self._model_variances()
        P = self.components_.T
        if self.n_components_ == P.shape[0]:  # a complete basis leaves no remainder
            return (P * variances) @ P.T
        cov = (P * (variances - noise)) @ P.T
        cov[np.diag_indices_from(cov)] += noise / self.laplacian_.mass
        return cov

    def get_precision(self):
        """The inverse of :meth:`get_covariance`, in closed form.

        ``A P diag(1 / v) P^T A + (A - A P P^T A) / noise``.

        Returns
        -------
        precision : ndarray of shape (n_features, n_features)
        """
        variances, noise = self._model_variances()
        AP = self.laplacian_.mass[:, None] * self.components_.T
        if self.n_components_ == AP.shape[0]:  # a complete basis leaves no remainder
            return (AP / variances) @ AP.T
        precision = (AP * (1.0 / variances - 1.0 / noise)) @ AP.T
        precision[np.diag_indices_from(precision)] += self.laplacian_.mass / noise
        return precision

    def covariance_operator(self):
        """The model's covariance as a matrix-free :class:`~scipy.sparse.linalg.LinearOperator`.

        Applies ``P diag(v) P^T + noise (A^-1 - P P^T)`` in
        ``O(n_features * n_components)`` per vector.

        Returns
        -------
        operator : scipy.sparse.linalg.LinearOperator of shape (n_features, n_features)
        """
        variances, noise = self._model_variances()
        P = self.components_.T
        inv_mass = 1.0 / self.laplacian_.mass

        def apply(V):
            coefficients = P.T @ V
            return P @ ((variances - noise)[:, None] * coefficients) + noise * inv_mass[:, None] * V

        n = P.shape[0]
        return LinearOperator((n, n), matvec=lambda v: apply(v.reshape(-1, 1))[:, 0],
                              matmat=apply, rmatvec=lambda v: apply(v.reshape(-1, 1))[:, 0],
                              dtype=np.float64)

    def score_samples(self, X):
        """Log-likelihood of each sample under the model.

        ``x ~ N(mean_, get_covariance())``; see the user guide for the model.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions on the vertices.

        Returns
        -------
        log_likelihood : ndarray of shape (n_samples,)
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=[np.float64, np.float32], reset=False)
        Y = (X.astype(np.float64, copy=False) - self.mean_) * np.sqrt(self.laplacian_.mass)
        Z = Y @ (np.sqrt(self.laplacian_.mass)[:, None] * self.components_.T)
        variances, noise = self._model_variances()
        return _log_likelihood(np.einsum("ij,ij->i", Y, Y), Z, variances, noise,
                               self.laplacian_)

    def score(self, X, y=None):
        """Mean log-likelihood of the samples under the model.

        Higher is better, so :class:`~sklearn.model_selection.GridSearchCV`
        and :class:`RegularizedPCACV` tune ``mu`` and ``n_components`` with
        no scorer; :func:`~skrpca.generalization_score` scores the
        reconstruction error instead.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions on the vertices.
        y : None
            Ignored.

        Returns
        -------
        score : float
            ``mean(score_samples(X))``.
        """
        return float(np.mean(self.score_samples(X)))

    def sample(self, n_samples=1, random_state=None):
        """Draw functions from the model.

        Parameters
        ----------
        n_samples : int, default=1
            Number of draws.
        random_state : int, RandomState instance or None, default=None
            Seeds the draws.

        Returns
        -------
        X : ndarray of shape (n_samples, n_features)
            ``mean_ + P (sqrt(v) z) + sqrt(noise) (A^(-1/2) e - P P^T A^(1/2) e)``
            with ``z`` and ``e`` standard normal.
        """
        check_is_fitted(self)
        n_samples = _validation.check_int(n_samples, "n_samples", minimum=1)
        rng = check_random_state(random_state)
        variances, noise = self._model_variances()
        P = self.components_.T
        sqrt_mass = np.sqrt(self.laplacian_.mass)
        Z = rng.standard_normal((n_samples, len(variances))) * np.sqrt(variances)
        E = rng.standard_normal((n_samples, P.shape[0]))
        rest = E / sqrt_mass - ((E * sqrt_mass) @ P) @ P.T
        return self.mean_ + Z @ P.T + np.sqrt(noise) * rest

    def complete(self, X, *, return_std=False):
        """Posterior mean of every entry of ``X`` given its observed entries.

        ``NaN`` marks an entry that is not observed. Under the model each row
        is ``mean_ + P w + e`` with ``w ~ N(0, diag(v - noise))`` and ``e ~
        N(0, noise A^-1)``; the missing entries get the mean of the Gaussian
        conditional given the observed ones, the observed entries keep their
        values. A row with nothing observed gets ``mean_``. For the x, y, z
        rows of partial poses use :func:`~skrpca.poses_to_samples` with
        ``allow_missing=True``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions with ``NaN`` where a value is not observed.
        return_std : bool, default=False
            Also return the posterior standard deviation of each entry (0 on
            observed entries).

        Returns
        -------
        X_completed : ndarray of shape (n_samples, n_features)
        X_std : ndarray of shape (n_samples, n_features)
            Only with ``return_std=True``.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=[np.float64], reset=False,
                          ensure_all_finite="allow-nan")
        variances, noise = self._model_variances()
        mass = self.laplacian_.mass
        # w = sqrt(variances - noise) u with u ~ N(0, I): a well-conditioned posterior.
        PS = self.components_.T * np.sqrt(np.maximum(variances - noise, 0.0))
        completed = X.copy()
        std = np.zeros_like(X)
        missing = np.isnan(X)
        patterns, inverse = np.unique(missing, axis=0, return_inverse=True)
        for pattern, rows in zip(patterns, _groups(inverse.ravel(), len(patterns))):
            if not pattern.any():
                continue
            observed = ~pattern
            B = PS[observed] * (mass[observed] / noise)[:, None]  # D_o^-1 P_o S
            K = np.eye(PS.shape[1]) + PS[observed].T @ B
            factor = scipy.linalg.cho_factor(K)
            residual = X[np.ix_(rows, observed)] - self.mean_[observed]
            u = scipy.linalg.cho_solve(factor, B.T @ residual.T)
            completed[np.ix_(rows, pattern)] = self.mean_[pattern] + (PS[pattern] @ u).T
            if return_std:
                spread = scipy.linalg.cho_solve(factor, PS[pattern].T)
                variance = np.einsum("ij,ji->i", PS[pattern], spread) + noise / mass[pattern]
                std[np.ix_(rows, pattern)] = np.sqrt(np.maximum(variance, 0.0))
        return (completed, std) if return_std else completed

    @property
    def _n_features_out(self):
        return self.components_.shape[0]

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.transformer_tags.preserves_dtype = ["float64", "float32"]
        return tags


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


def _prepare(X, laplacian, center):
    """Mean, data factor ``G``, total variance and prior scale of validated ``X``."""
    n_samples, n_features = X.shape
    X64 = X.astype(np.float64, copy=False)
    mean = X64.mean(axis=0) if center else np.zeros(n_features)
    # Column-major (a transposed view where X is row-major): the solvers' products
    # G^T V read it in the order BLAS wants, 2.5 times as fast at 655k vertices.
    G = np.asfortranarray(
        ((X64 - mean) * (np.sqrt(laplacian.mass) / np.sqrt(max(n_samples - 1, 1)))).T)
    data_values = _gram_eigenvalues(G)
    sigma_1 = float(data_values[0]) if data_values.size else 0.0
    lambda_1 = laplacian._lambda_1()
    if lambda_1 is None:
        scale = 0.0
    else:
        scale = (sigma_1 if sigma_1 > 0 else 1.0) * lambda_1
    return mean, G, float(data_values.sum()), float(scale)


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
    """The eigen solver of one fit: ``eig(solver, G, t, n, forced)``."""
    n_vertices = laplacian.n_vertices
    state = {}

    def eig(solver, G, t, n, forced):
        n_forced = 0 if forced is None else forced.shape[1]
        if n == 0:
            return np.zeros(0), np.zeros((n_vertices, 0)), solver
        if solver == "dense" or (G is None and n >= n_vertices - n_forced):
            # (the completion at mu = 0 of a problem too small for ARPACK, too)
            return (*_solvers.solve_dense(laplacian, G, t, n, forced), "dense")
        if solver == "krylov":
            if "basis" not in state:
                start = _solvers.krylov_start(laplacian, data, _solvers.N_RANDOM, rng)
                state["basis"] = _solvers.KrylovBasis(
                    laplacian, start, constants=keep_constants,
                    capacity=_solvers.krylov_capacity(n_vertices, n), verbose=verbose)
            result = state["basis"].solve(G, t, n, forced, tol)
            if result is not None:
                return (*result, "krylov")
        if solver == "lanczos":
            result = _solvers.solve_lanczos(laplacian, G, t, n, forced, tol=tol,
                                            random_state=rng, verbose=verbose)
            if result is not None:
                return (*result, "lanczos")
        v0 = rng.uniform(-1, 1, n_vertices)
        return (*_solvers.solve_arpack(laplacian, G, t, n, forced, tol=tol, v0=v0,
                                       verbose=verbose), "arpack")

    return eig


def _dense_parts(solution):
    values, parts, used = solution
    return values, _solvers.stack(parts), used


def _set_fitted(estimator, laplacian, values, Q, ratio, mean, scale, n_samples, solver,
                total_variance):
    """Set the fitted attributes from symmetric-frame eigenpairs."""
    components = _operators.flip_signs((Q / np.sqrt(laplacian.mass)[:, None]).T)
    estimator.components_ = components
    estimator.explained_variance_ = np.maximum(values, 0.0)
    estimator.explained_variance_ratio_ = np.clip(ratio, 0.0, None)
    estimator.mean_ = mean
    estimator.prior_scale_ = float(scale)
    estimator.n_components_ = components.shape[0]
    estimator.n_samples_ = n_samples
    estimator.laplacian_ = laplacian
    estimator.solver_ = solver
    kept = estimator.mu > 0 and estimator.keep_constants
    estimator.n_constants_ = min(components.shape[0], laplacian.n_connected_components) if (
        kept) else 0
    estimator._total_variance = float(total_variance)
    estimator.__dict__.pop("_noise_variance", None)


def _noise_variance(laplacian, t, total_variance, explained_variance):
    """Mean of the discarded eigenvalues of ``G G^T + t L^+``, from its trace
    ``total_variance + t trace(L^+)``."""
    n_features, n_components = laplacian.n_vertices, len(explained_variance)
    if n_components >= n_features:
        return 0.0
    trace = total_variance + (t * laplacian._pinv_trace() if t > 0 else 0.0)
    return max(float(trace - np.sum(explained_variance)), 0.0) / (n_features - n_components)


def _model_variances(explained_variance, noise):
    """The model's variances ``max(explained_variance, noise)`` and its noise, floored.

    The floor keeps the density proper: a kept constant with less sample
    variance than the remainder gets the remainder's, and a model with no
    remainder (``noise == 0``) gets ``eps`` times its largest variance.
    """
    largest = max(float(np.max(explained_variance, initial=0.0)), noise, np.finfo(float).tiny)
    noise = max(noise, np.finfo(float).eps * largest)
    return np.maximum(explained_variance, noise), noise


def _log_likelihood(squared, Z, variances, noise, laplacian):
    """Gaussian log-density of rows with ``||A^(1/2)(x - mean)||^2 = squared`` and
    coordinates ``Z`` along the components (``variances``), remainder ``noise``."""
    n_features = laplacian.n_vertices
    n_components = len(variances)
    log_det = np.sum(np.log(variances)) + (n_features - n_components) * np.log(noise)
    mahalanobis = (Z**2) @ (1.0 / variances)
    if n_components < n_features:  # a complete basis leaves no remainder
        captured = np.einsum("ij,ij->i", Z, Z)
        mahalanobis += np.maximum(squared - captured, 0.0) / noise
    return -0.5 * (n_features * np.log(2 * np.pi) + log_det + mahalanobis
                   - laplacian._log_mass_sum())


def _groups(labels, n_groups):
    """Indices of each label, for labels ``0 .. n_groups - 1``."""
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n_groups + 1))
    return [order[bounds[i]:bounds[i + 1]] for i in range(n_groups)]


def _variance_ratio(Q, G, total_variance):
    """Fraction of the sample variance along each (symmetric-frame) column of ``Q``."""
    projected = G.T @ Q  # q^T G G^T q = ||G^T q||^2, one product over Q
    captured = np.einsum("ij,ij->j", projected, projected)
    if total_variance <= 0:
        return np.zeros_like(captured)
    return captured / total_variance


def _squared_errors(estimator, X):
    """``sum_v mass_v (x_v - x_hat_v)^2`` of each row of ``X`` (validated here)."""
    X = validate_data(estimator, X, dtype=[np.float64, np.float32], reset=False)
    return (_reconstruction_residual(estimator, X) ** 2) @ estimator.laplacian_.mass


def _reconstruction_residual(estimator, X):
    """``Xc - Xc A P P^T`` in float64, for validated ``X``."""
    Xc = X.astype(np.float64, copy=False) - estimator.mean_
    components = estimator.components_
    coordinates = (Xc * estimator.laplacian_.mass) @ components.T
    return Xc - coordinates @ components


def _gram_eigenvalues(G):
    """Eigenvalues of ``G G^T`` (nonzero part), descending, via the smaller Gram."""
    if G.shape[0] >= G.shape[1]:
        values = np.linalg.eigvalsh(G.T @ G)
    else:
        values = np.linalg.eigvalsh(G @ G.T)
    return np.clip(values[::-1], 0.0, None)
