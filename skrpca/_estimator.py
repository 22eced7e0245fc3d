"""The RegularizedPCA estimator."""

import warnings
from numbers import Integral, Real

import numpy as np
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

from . import _data, _gaussian, _operators, _solvers, _validation
from ._fitting import (
    _check_laplacian,
    _check_prior_weight,
    _dense_parts,
    _in_units,
    _Log,
    _log_likelihood,
    _model_variances,
    _noise_variance,
    _prepare_scaled,
    _prior_scale,
    _set_fitted,
    _single_fit_eig,
    _variance_ratio,
)
from ._laplacian import Laplacian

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
        Choose it by cross-validation: :class:`RegularizedPCACV` with the
        poses as groups, and from few poses with both the likelihood and
        :func:`~skrpca.generalization_score` and
        ``refit=mu_between_scores``; see the user guide.

    laplacian : Laplacian or None, default=None
        The operator of the surface the rows of ``X`` live on, with
        ``n_vertices == n_features``. ``None`` uses
        ``path_laplacian(n_features)``, the chain over ordered features,
        built at fit time (so a default instance fits any ``X``). For
        functions on a mesh or a point cloud this default is wrong (it links
        vertex ``i`` to ``i + 1`` in storage order): pass
        ``cotangent_laplacian(mesh)`` or ``knn_laplacian(points)``.

    center : bool, default=True
        Subtract the column mean before computing the covariance. The
        default is wrong for coordinate functions of shapes (rows x, y, z of
        each pose, from :func:`~skrpca.poses_to_samples`): use
        ``center=False``, as a column mean would mix x with y.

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
          the same kind of bound (``tol=0`` meaning ``1e-10``);
          ``"lanczos"`` (then ARPACK) takes over if that fails within
          ``max(8 n_components, 800)`` vectors.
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
        failure to converge, or a leading pair that the check after it
        finds ARPACK missed (a copy of a repeated eigenvalue, on a symmetric
        shape), raises :class:`~skrpca.ConvergenceError`.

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
        variance (one sample with ``center=True``, identical samples, all-zero
        samples with ``center=False``) ``sigma_1`` is taken as 1, so the
        prior alone shapes the basis. Identical samples count as such when
        ``sigma_1`` is no more than the rounding of their mean can leave,
        ``((64 + n_samples) eps)^2 sum_j mass_j m_j^2 n_samples / (n_samples -
        1)`` with ``m_j = max_i |X_ij|`` the largest entry of column ``j``, and
        any samples when it is no more than ``(64 eps)^2 sum_j mass_j m_j^2
        n_samples / (n_samples - 1)``. When ``W`` is zero (every vertex its
        own component) ``prior_scale_`` is 0 and the prior vanishes.

    noise_variance_ : float
        Variance of the isotropic remainder of the Gaussian model (see
        Notes), computed on first use.

    n_components_ : int
        Number of components.

    left_out_variance_ : float
        0 when the fit saw the whole covariance (always for in-memory ``X``
        of up to ``2**26`` entries, and through the Gram pass). When a
        randomized range finder compressed the data term to its leading
        ``rank = 2 n_components + 10`` directions, an estimate of the
        ``(rank + 1)``-th eigenvalue of ``A^(1/2) C A^(1/2)``, the largest
        part left out (a Rayleigh-Ritz value, a lower bound that the power
        passes make close); 0 too when ``X - mean_`` has at most that rank,
        and the fit is then exact. See Notes.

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
    ``complete(..., covariance="truncated")`` its posterior mean given the
    observed entries, ``sample`` draws from it. By default ``complete``
    conditions the exact Gaussian of the regularized covariance instead,
    ``N(mean_, C + t W^+)`` (see :meth:`complete`). The reconstruction error is
    :func:`~skrpca.generalization_score`.

    **dtypes.** The eigenproblem is solved in float64; float32 input gives
    float32 output from ``transform`` and ``inverse_transform``.

    **Units.** The fit runs on ``X`` times the power of two that brings
    ``max |X|`` near 1 (an exact scaling), so no product underflows or
    overflows and the basis does not depend on the units of ``X``; the
    variances are given in the units of ``X``. If they are outside the range
    of float64 numbers (``|X|`` past about ``1e150`` or below ``1e-150``)
    ``fit`` raises a ``ValueError``.

    **No variance.** With no sample variance and no prior (``mu = 0``, or a
    Laplacian with no edges) the model is a point mass, and
    ``score_samples``, ``score``, ``get_covariance``, ``get_precision`` and
    ``sample`` raise a ``ValueError``; with ``mu > 0`` the prior alone gives
    a proper density.

    **X larger than memory.** ``fit`` accepts a :class:`dask.array.Array`
    chunked along the rows (chunks along the columns are merged) and a
    :class:`numpy.memmap`, and reads them by blocks of rows, never whole; so
    does an in-memory ``X`` of more than ``2**26`` entries (its data factor
    and its image under ``L^+`` would outgrow a Krylov basis' 1 GiB). The
    data term is first reduced to a factor with few columns: where the
    columns are few, one pass accumulates their Gram, which is exact;
    otherwise a randomized range finder (Halko, Martinsson & Tropp) takes
    three passes and keeps ``2 n_components + 10`` directions. With
    ``center=True`` one more pass computes the mean. Each block is converted
    to float64 on its own, so a float32 ``X`` is never copied whole.
    ``transform``, ``inverse_transform``, ``score_samples`` and ``complete``
    of a Dask array return Dask arrays, lazy and computed by blocks of rows;
    of a memory map, ndarrays computed block by block. See the user guide,
    "Shape banks larger than memory".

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
        X : array-like, dask.array.Array or numpy.memmap of shape (n_samples, n_features)
            One function on the vertices per row; for poses of a shape,
            ``poses_to_samples(vertices)``. A Dask array or a memory map is read
            by blocks of rows (see Notes of the class).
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
        if _data.is_out_of_core(X):
            return self.transform(X)
        return self._coordinates(X)

    def _fit(self, X):
        if _data.is_out_of_core(X):
            X = _data.check_rows(self, X)
        else:
            _check_not_poses(X)
            X = _validate(self, X, reset=True, method="fit")
        n_samples, n_features = X.shape
        laplacian = _check_laplacian(self.laplacian, n_features)
        n_wanted = self._check_n_components(n_samples, n_features)
        log = _Log(type(self).__name__, self.verbose)
        log.operator(laplacian)
        rng = check_random_state(self.random_state)
        if not _data.is_out_of_core(X) and _data.holds_rows(n_samples, n_features):
            # In units where products of entries stay in range (a power of two: the
            # basis is the same bit for bit); the variances are brought back to X's
            # units below.
            mean, G, total_variance, scale, k = _prepare_scaled(X, laplacian, self.center)
            left_out, passes = 0.0, 1
            orthogonal = n_samples > n_features  # G is then a factor of G G^T
        else:
            with log.stage(lambda: f"data term ({term.method}, {term.passes} passes)"):
                term = _data.reduce_rows(_data.RowBlocks(X), laplacian.mass, self.center,
                                         n_wanted, rng)
            mean, G, total_variance = term.mean, term.G, term.total_variance
            scale = _prior_scale(term.values[0] if term.values.size else 0.0, laplacian)
            left_out, passes, k = term.left_out, term.passes, term.k
            orthogonal = True
        t = _check_prior_weight(self.mu, scale)
        _check_prior_weight(self.mu, _in_units(np.zeros(0), total_variance, scale, k)[2])
        eig = _single_fit_eig(laplacian, G, self.tol, rng, self.keep_constants,
                              verbose=self.verbose)

        def solve(n):
            solver = _solvers.choose_solver(n_features, n, self.solver)
            return _solvers.solve_problem(
                laplacian, G, t, n, mu_zero=self.mu == 0,
                keep_constants=self.keep_constants, eig=lambda *a: eig(solver, *a),
                label=solver, orthogonal=orthogonal)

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
            if total_variance > 0 and ratio.sum() < self.n_components:
                warnings.warn(
                    f"n_components={self.n_components} needs the complete basis, which "
                    f"solver={self.solver!r} cannot compute; kept {len(values)} "
                    f"components, which hold {ratio.sum():.6g} of the variance. Use "
                    "solver='dense' for the complete basis.", UserWarning, stacklevel=5)
            n_keep = int(np.searchsorted(np.cumsum(ratio), self.n_components, side="right") + 1)
            n_keep = min(n_keep, len(values))
            values, Q, ratio = values[:n_keep], Q[:, :n_keep], ratio[:n_keep]
        values, total_variance, scale = _in_units(values, total_variance, scale, k)
        # The exact Gaussian of complete() takes the data in X's units, like the mean.
        _set_fitted(self, laplacian, values, Q, ratio, mean, scale, n_samples, used,
                    total_variance, data=np.ldexp(G, -k, out=G))
        self.left_out_variance_ = float(np.ldexp(left_out, -2 * k))
        self._data_passes = passes
        return X

    def _check_n_components(self, n_samples, n_features):
        """The number of eigenpairs to compute."""
        if self.n_components is None:
            return min(n_samples, n_features)
        if isinstance(self.n_components, bool):  # an int to Python, not a count
            raise TypeError(
                f"n_components must be an int, a float in (0, 1) or None, got "
                f"{self.n_components!r}.")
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
        if (self.n_components == n_features and self.mu > 0
                and self.solver not in ("auto", "dense")):
            # Said before the operator is factored (the solve would find it later); at
            # mu = 0 the remainder past the data span is solved densely.
            raise ValueError(
                f"solver={self.solver!r} computes fewer functions than n_features="
                f"{n_features}, and n_components={self.n_components} were asked; use "
                "solver='dense' for a complete basis, or fewer components.")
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

    @_data.by_row_blocks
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
        X = _validate(self, X, reset=False, method="transform")
        return self._coordinates(X)

    @_data.by_row_blocks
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
        scale = self._whitening_scale() if self.whiten else None
        out = np.empty((Z.shape[0], self.components_.shape[1]), dtype=Z.dtype)
        # By blocks of rows, in float64: the output, not the few coordinates, is what
        # is large (a float32 bank is never formed whole in float64).
        for rows in _data.row_slices(*out.shape):
            coordinates = Z[rows].astype(np.float64, copy=False)
            if scale is not None:
                coordinates = coordinates * scale
            block = coordinates @ self.components_
            block += self.mean_
            out[rows] = block
        return out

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
            cached = _noise_variance(self.laplacian_, self._prior_weight,
                                     self._total_variance, self.explained_variance_)
            self._noise_variance = cached
        return cached

    def _model_variances(self):
        """Variances of the model along the components and of the remainder, floored."""
        noise = self.noise_variance_
        if noise == 0 and not np.any(self.explained_variance_ > 0):
            raise ValueError(
                "the model has no variance to floor: the training samples have none (one "
                "sample with center=True, identical samples, or all-zero samples with "
                "center=False) and there is no prior (mu=0, or a Laplacian with no edges), "
                "so the Gaussian model is a point mass. Fit with mu > 0, whose prior gives "
                "it a proper density, or on samples that vary."
            )
        return _model_variances(self.explained_variance_, noise)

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
        # In units of the largest variance (the inverses then stay in range), scaled
        # back at the end: inf only where an entry is past float64's range.
        unit = max(float(np.max(variances, initial=0.0)), noise)
        variances, noise = variances / unit, noise / unit
        if self.n_components_ == AP.shape[0]:  # a complete basis leaves no remainder
            precision = (AP / variances) @ AP.T
        else:
            precision = (AP * (1.0 / variances - 1.0 / noise)) @ AP.T
            precision[np.diag_indices_from(precision)] += self.laplacian_.mass / noise
        with np.errstate(over="ignore"):
            precision /= unit
        if not np.all(np.isfinite(precision)):
            raise ValueError(
                "the precision of this model is past the range of float64 numbers (its "
                f"smallest variance is {unit * float(np.min(variances, initial=noise)):.3g});"
                " fit X in larger units (a constant factor) to form it.")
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

    @_data.by_row_blocks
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
        X = _validate(self, X, reset=False, method="score_samples")
        Y = (X.astype(np.float64, copy=False) - self.mean_) * np.sqrt(self.laplacian_.mass)
        # Each row in units of a power of two that brings its largest entry near 1: its
        # squares stay in range, and the log-likelihood of a row far from the model is
        # -inf, not inf - inf.
        k = _data.row_exponents(Y)
        overflowed = ~np.all(np.isfinite(Y), axis=1)  # X - mean_ past float64's range
        Y = np.ldexp(Y, k[:, None])
        Z = Y @ (np.sqrt(self.laplacian_.mass)[:, None] * self.components_.T)
        variances, noise = self._model_variances()
        log_likelihood = _log_likelihood(np.einsum("ij,ij->i", Y, Y), Z, variances, noise,
                                         self.laplacian_, exponents=k)
        log_likelihood[overflowed] = -np.inf
        return log_likelihood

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

    # In memory, the rows that share a missing pattern share one factorization.
    @_data.by_row_blocks(in_memory=False)
    def complete(self, X, *, return_std=False, covariance="exact", noise_variance=0.0):
        """Posterior mean of every entry of ``X`` given its observed entries.

        ``NaN`` marks an entry that is not observed; each row is conditioned
        on its own observed entries, and rows sharing a pattern of missing
        entries (the x, y, z rows of a pose) share one factorization. For the
        rows of partial poses use :func:`~skrpca.poses_to_samples` with
        ``allow_missing=True``.

        With ``covariance="exact"`` (default) a row is ``x ~ N(mean_, C + t
        W^+)``, the covariance whose eigenfunctions are the components
        (``C`` the sample covariance, ``t = mu * prior_scale_``, ``W^+`` in
        the ``A`` inner product), with a flat prior on the locally constant
        functions (for either ``keep_constants``). Its precision is the sparse ``W / t`` less a term of rank
        ``n_samples_``, so the conditional takes one sparse Cholesky
        factorization of the missing block of ``W`` and ``n_samples_`` solves
        per pattern; no ``n_features x n_features`` array is formed.
        ``mu = 0`` is the limit ``mu -> 0+``: the fit of the data span to the
        observed part (in the energy of ``W``) plus the harmonic completion
        of what it leaves; as ``mu`` grows the completion tends to the
        harmonic fill ``-W_mm^-1 W_mo (x_o - mean_o)`` about the mean. The
        result depends on ``mu``, ``center`` and the training data, not on
        ``n_components``; the fit keeps the scaled training data for it
        (``n_features x n_samples_`` numbers). Where the fit compressed the
        data term (``left_out_variance_ > 0``: a randomized range finder on
        a large or out-of-core ``X``, see Notes of the class), ``C`` is that
        compressed covariance, of rank ``2 n_components + 10``, and the
        completion then depends on ``n_components`` too. A connected piece of
        the surface with no observed entry gets ``mean_`` and a standard
        deviation of ``inf`` (its constant, with a flat prior, is not
        determined), with a warning.

        ``covariance="truncated"`` conditions the model of :meth:`score`
        instead, ``P diag(v) P^T + noise (A^-1 - P P^T)``: outside the
        ``n_components_`` components a function is white noise, so nothing
        ties a missing value to its neighbours. A model that holds no
        training data factor (one not fitted by ``fit``) uses it, with a
        warning.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions with ``NaN`` where a value is not observed.
        return_std : bool, default=False
            Also return the posterior standard deviation of each entry (0 on
            observed entries without ``noise_variance``). Exact up to
            20,000 unknowns of a pattern (blocked sparse solves); past that
            the sparse part of each variance is the mean square of 200 exact
            posterior draws (a relative standard deviation of 10% on it).
        covariance : {"exact", "truncated"}, default="exact"
            The Gaussian to condition, see above.
        noise_variance : float, default=0.0
            Variance of independent noise on each observed entry, in the
            squared units of ``X`` (``"exact"`` only). The observed entries
            are then estimated too (denoised); for ``mu > 0``, as it goes to
            0 the result tends to exact interpolation. At ``mu = 0`` (the
            limit ``mu -> 0+`` at this noise) the smooth part of the model is
            the locally constant functions alone: a row is ``mean_`` plus the
            data span plus a constant on each piece, fitted to the observed
            entries, which then move by what that leaves of them for every
            noise variance. For ``mu > 0`` a noise variance whose precision
            against the prior, ``mu * prior_scale_ / noise_variance``, is not
            a float64 number or below ``1e-12`` times the largest diagonal
            entry of ``W`` (observations that carry no information the
            factorization can resolve) raises a ``ValueError``.

        Returns
        -------
        X_completed : ndarray of shape (n_samples, n_features)
            Of the dtype of ``X`` (float32 or float64).
        X_std : ndarray of shape (n_samples, n_features)
            Only with ``return_std=True``.

        See Also
        --------
        sample_completions : Draws from the same posterior.

        Examples
        --------
        >>> import numpy as np
        >>> from skrpca import RegularizedPCA
        >>> t = np.linspace(0, 1, 40)
        >>> X = np.array([np.sin(2 * np.pi * (t - s)) for s in (0.0, 0.3, 0.6)])
        >>> model = RegularizedPCA(3, mu=0.01, center=False).fit(X)
        >>> x = np.sin(2 * np.pi * (t - 0.45))
        >>> partial = x.copy()
        >>> partial[10:20] = np.nan
        >>> filled, std = model.complete(partial[None], return_std=True)
        >>> bool(np.abs(filled[0, 10:20] - x[10:20]).max() < 0.05)
        True
        >>> bool(np.all(std[0, 10:20] > 0) and np.all(std[0, :10] == 0))
        True
        """
        X, covariance, noise = self._check_completion(X, covariance, noise_variance)
        if covariance == "truncated":
            # The model's own noise variance, not the observations' (0 here).
            variances, model_noise = self._model_variances()
            completed, std = _gaussian.complete_truncated(
                X, self.mean_, self.components_, variances, model_noise,
                self.laplacian_.mass, return_std=return_std)
        else:
            completed, std, _ = self._complete_exact(X, return_std, 0, None, noise)
        completed = completed.astype(X.dtype, copy=False)
        return (completed, std.astype(X.dtype, copy=False)) if return_std else completed

    def sample_completions(self, X, n_draws=1, *, noise_variance=0.0, random_state=None):
        """Draws of every row of ``X`` from its posterior given its observed entries.

        The exact Gaussian of :meth:`complete` (``covariance="exact"``): the
        missing entries (and, with ``noise_variance``, the observed ones)
        are drawn from their joint conditional distribution, from one sparse
        Cholesky factorization of the missing block of ``W`` per pattern and
        the low-rank correction; the mean of many draws is
        ``complete(X)``. A connected piece with no observed entry gets
        ``mean_`` (its level has a flat prior, from which nothing is drawn),
        with a warning.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions with ``NaN`` where a value is not observed.
        n_draws : int, default=1
            Number of draws of each row.
        noise_variance : float, default=0.0
            Variance of independent noise on each observed entry, as in
            :meth:`complete`.
        random_state : int, RandomState instance or None, default=None
            Seeds the draws.

        Returns
        -------
        draws : ndarray of shape (n_draws, n_samples, n_features)
            Of the dtype of ``X``; observed entries keep their values
            without ``noise_variance``.

        Examples
        --------
        >>> import numpy as np
        >>> from skrpca import RegularizedPCA
        >>> t = np.linspace(0, 1, 40)
        >>> X = np.array([np.sin(2 * np.pi * (t - s)) for s in (0.0, 0.3, 0.6)])
        >>> model = RegularizedPCA(3, mu=0.01, center=False).fit(X)
        >>> partial = np.sin(2 * np.pi * (t - 0.45))[None]
        >>> partial[0, 10:20] = np.nan
        >>> model.sample_completions(partial, 5, random_state=0).shape
        (5, 1, 40)
        """
        X, _, noise = self._check_completion(X, "exact", noise_variance, fallback=False)
        n_draws = _validation.check_int(n_draws, "n_draws", minimum=1)
        rng = check_random_state(random_state)
        _, _, draws = self._complete_exact(X, False, n_draws, rng, noise)
        return draws.astype(X.dtype, copy=False)

    def _complete_exact(self, X, return_std, n_draws, rng, noise):
        """:func:`_gaussian.complete_exact` of this model, warning of unobserved pieces."""
        completed, std, draws, n_dead = _gaussian.complete_exact(
            X, self.mean_, self.laplacian_, self._data_factor, self._prior_weight,
            return_std=return_std, n_draws=n_draws, rng=rng, noise=noise)
        if n_dead:
            _validation.warn_at_caller(
                f"{n_dead} row(s) have a connected piece of the surface with no observed "
                "entry; those pieces were given mean_ (their level is not determined by "
                "the observed entries), and a standard deviation of inf where one is "
                "asked for.")
        return completed, std, draws

    def _check_completion(self, X, covariance, noise_variance, fallback=True):
        """Validated ``X``, ``covariance`` and noise variance of a completion."""
        check_is_fitted(self)
        X = validate_data(self, X, dtype=[np.float64, np.float32], reset=False,
                          ensure_all_finite="allow-nan")
        if covariance not in ("exact", "truncated"):
            raise ValueError(
                f"covariance must be 'exact' or 'truncated', got {covariance!r}.")
        noise = np.nan
        if isinstance(noise_variance, Real) and not isinstance(noise_variance, bool):
            try:  # a Fraction is a number; an int past float64's range is not finite
                noise = float(noise_variance)
            except OverflowError:
                pass
        if not np.isfinite(noise) or noise < 0:
            raise ValueError(
                f"noise_variance must be a finite number >= 0, got {noise_variance!r}.")
        if noise > 0 and covariance == "truncated":
            raise ValueError("noise_variance > 0 needs covariance='exact'.")
        if covariance == "exact" and getattr(self, "_data_factor", None) is None:
            if noise > 0 or not fallback:
                raise ValueError(
                    "this model holds no training data factor (it was not fitted by "
                    "RegularizedPCA.fit), which the exact model needs.")
            _validation.warn_at_caller(
                "this model holds no training data factor (it was not fitted by "
                "RegularizedPCA.fit); completing with covariance='truncated'.")
            covariance = "truncated"
        return X, covariance, noise

    @property
    def _n_features_out(self):
        return self.components_.shape[0]

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.transformer_tags.preserves_dtype = ["float64", "float32"]
        return tags


def _check_not_poses(X):
    """Refuse an ``(n_poses, n_vertices, 3)`` array of poses, naming the conversion."""
    shape = getattr(X, "shape", None)
    if shape is None and isinstance(X, (list, tuple)):
        shape = np.shape(X) if len(X) and np.ndim(X[0]) == 2 else None
    if shape is not None and len(shape) == 3 and shape[2] == 3:
        raise ValueError(
            f"X has shape {tuple(shape)}, like poses of vertices; RegularizedPCA expects one "
            "function on the vertices per row, (n_samples, n_features): for the x, y, z "
            "coordinates of poses use X = poses_to_samples(vertices), and center=False."
        )


_MISSING_ADVICE = {
    "fit": "fit needs every entry of its samples",
    "transform": "transform needs every entry",
    "score_samples": "the likelihood needs every entry",
}


def _validate(estimator, X, *, reset, method):
    """``validate_data`` as float64 or float32, with a NaN pointing to ``complete``."""
    try:
        return validate_data(estimator, X, dtype=[np.float64, np.float32], reset=reset)
    except ValueError as exc:
        if "contains NaN" not in str(exc):
            raise
        raise ValueError(
            f"X contains NaN: {_MISSING_ADVICE[method]}. For rows with missing entries (NaN "
            "where a vertex is not observed, such as a partial scan) use complete(X) on a "
            "fitted model, which fills them with their posterior mean; for partial poses "
            "build X with poses_to_samples(vertices, allow_missing=True)."
        ) from None


def _error_norms(estimator, X):
    """``sqrt(sum_v mass_v (x_v - x_hat_v)^2)`` of each row of ``X`` (validated here)."""
    X = validate_data(estimator, X, dtype=[np.float64, np.float32], reset=False)
    return _data.weighted_norms(_reconstruction_residual(estimator, X),
                                estimator.laplacian_.mass)


def _reconstruction_residual(estimator, X):
    """``Xc - Xc A P P^T`` in float64, for validated ``X``."""
    Xc = X.astype(np.float64, copy=False) - estimator.mean_
    components = estimator.components_
    coordinates = (Xc * estimator.laplacian_.mass) @ components.T
    return Xc - coordinates @ components
