"""RegularizedPCACV: RegularizedPCA with mu and n_components chosen by cross-validation."""

import sys
import time
import warnings
from numbers import Integral, Real

import numpy as np
from scipy.stats import rankdata
from sklearn.base import (
    BaseEstimator,
    ClassNamePrefixFeaturesOutMixin,
    TransformerMixin,
    _fit_context,
)
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import check_cv
from sklearn.utils import _safe_indexing, check_random_state, indexable
from sklearn.utils._param_validation import Interval
from sklearn.utils.validation import check_is_fitted

from . import _solvers
from ._operators import in_sized_pools
from ._scoring import generalization_score, log_likelihood_score
from ._estimator import RegularizedPCA, _validate
from ._fitting import (
    _check_laplacian,
    _check_prior_weight,
    _dense_parts,
    _Log,
    _log_likelihood,
    _model_variances,
    _noise_variance,
    _prepare,
    _set_fitted,
    _single_fit_eig,
    _variance_ratio,
)

__all__ = ["RegularizedPCACV"]


class RegularizedPCACV(ClassNamePrefixFeaturesOutMixin, TransformerMixin, BaseEstimator):
    """Regularized PCA with ``mu`` and ``n_components`` chosen by cross-validation.

    Evaluates every pair of ``mus`` and ``n_components`` on every fold of
    ``cv``, picks the best mean test score, refits
    :class:`RegularizedPCA` with it on all of ``X`` and then transforms like
    it. The result is that of ``GridSearchCV(RegularizedPCA(...), {"mu":
    mus, "n_components": n_components}, cv=cv, scoring=scoring)``, to the
    solver's tolerance, at a fraction of the cost, because the whole grid is
    solved at once:

    - the operator is factored once, and one block Krylov space, built from
      the span of all the rows of ``X`` and a few random functions, holds
      the solution of every fold and every ``mu`` (see
      ``solver="krylov"`` of :class:`RegularizedPCA`); each problem then
      costs a small dense eigenproblem, accepted only if a bound on its
      true residual meets the tolerance, and solved by block Lanczos
      otherwise;
    - each problem is solved once, for the largest ``n_components``: the
      leading components of a solution are the solution for fewer;
    - with the default ``scoring`` (the log-likelihood of
      :meth:`RegularizedPCA.score`) and with ``generalization_score`` the
      held-out scores are computed in the coordinates of the Krylov basis,
      without forming the components.

    Read more in the :doc:`user guide </guide>`.

    Parameters
    ----------
    n_components : int or sequence of int, default=(10, 20, 50, 100)
        The numbers of components to try, each between 1 and
        ``n_features``; an int is a grid of one.
    mus : float or sequence of float, default=(1e-3, 1e-2, 1e-1, 1.0, 10.0)
        The values of ``mu`` to try, each nonnegative; a float is a grid of
        one.
    laplacian : Laplacian or None, default=None
        As in :class:`RegularizedPCA`.
    center : bool, default=True
        As in :class:`RegularizedPCA`.
    keep_constants : bool, default=True
        As in :class:`RegularizedPCA`.
    whiten : bool, default=False
        As in :class:`RegularizedPCA` (it does not change the default score).
    cv : int, cross-validation generator or iterable, default=None
        As in :class:`~sklearn.model_selection.GridSearchCV`: ``None`` is
        5-fold :class:`~sklearn.model_selection.KFold`. For the rows x, y, z
        of poses, pass :class:`~sklearn.model_selection.GroupKFold` and
        ``groups=pose_groups(n_poses)`` to ``fit``: other folds split a pose's
        rows between training and test, where they are not independent
        (``fit`` warns when the rows look like poses of the ``laplacian``'s
        surface).
    scoring : callable, dict or None, default=None
        ``None`` is :meth:`RegularizedPCA.score`, the held-out log-likelihood
        (to choose ``mu`` from few poses, score with it and
        :func:`~skrpca.generalization_score` in a dict and refit with
        :func:`~skrpca.mu_between_scores`; see the user guide); otherwise a
        ``callable(estimator, X, y=None)`` such as
        :func:`~skrpca.generalization_score`, or a dict of them, as in
        :class:`~sklearn.model_selection.GridSearchCV` (``y`` is the held-out
        part of the ``y`` given to :meth:`fit`, and not passed where there
        is none). The scorers scikit-learn names by strings compare
        predictions with targets and are refused.
        :func:`~skrpca.log_likelihood_score` (the default's, to name it in a
        dict) and :func:`~skrpca.generalization_score` are computed from the
        coordinates in the basis; other scorers are called on a fitted
        :class:`RegularizedPCA` per candidate and fold, which forms its
        components: slower. A scorer that raises stops the search (there is
        no ``error_score``: the folds and candidates share their solves).
    refit : bool, str or callable, default=True
        Refit the best candidate on all of ``X``. With named metrics (a
        ``scoring`` dict, even of one, or a callable that returns a dict),
        the name of the one that chooses, as in ``GridSearchCV``. A callable takes ``cv_results_`` and
        returns the index of the candidate to refit, as in ``GridSearchCV``
        (``best_score_`` is then not set): for example
        :func:`~skrpca.mu_between_scores`, the rule to choose ``mu`` with
        few poses (see the user guide).
    solver : {"auto", "krylov", "lanczos", "arpack", "dense"}, default="auto"
        How the problems of the grid are solved. ``"auto"`` is ``"dense"``
        where :class:`RegularizedPCA` would be dense, otherwise ``"krylov"``
        when one basis of ``max(8 max(n_components), 800)`` vectors fits in
        1 GiB with room for 12 block steps as wide as the data, and
        ``"lanczos"`` (one solve per fold and ``mu``) when it does not.
    tol : float, default=0.0
        As in :class:`RegularizedPCA`.
    random_state : int, RandomState instance or None, default=None
        Seeds the random functions of the Krylov basis and the start blocks
        of the other iterative solvers.
    verbose : int, default=0
        0 prints nothing; 1 prints the stages with their times (the
        factorization, ``lambda_1``, the Krylov basis, the grid, the refit);
        2 also each fold and ``mu``, and the solvers' progress.

    Attributes
    ----------
    mu_ : float or int
        The chosen ``mu`` (an integer of ``mus`` stays one, of its own type).
    n_components_ : int
        The chosen number of components.
    best_score_ : float
        Mean cross-validated score of the chosen candidate (not set with a
        callable ``refit``).
    best_params_ : dict
        ``{"mu": mu_, "n_components": n_components_}``.
    best_index_ : int
        Index of the chosen candidate in ``cv_results_``.
    best_estimator_ : RegularizedPCA
        The chosen candidate fitted on all of ``X`` (if ``refit``); its
        ``solver_`` says which solver computed it.
    cv_results_ : dict of ndarray
        With the keys of :class:`~sklearn.model_selection.GridSearchCV`
        (``params``, ``param_mu``, ``param_n_components``,
        ``split<k>_test_<score>``, ``mean_test_<score>``,
        ``std_test_<score>``, ``rank_test_<score>``, ``mean_fit_time``,
        ``std_fit_time``, ``mean_score_time``, ``std_score_time``), the
        candidates in the same order, so that ``pandas.DataFrame(cv_results_)``
        reads the same. The fit time of a candidate is that of the solve of
        its fold and ``mu``, shared by every ``n_components``.
    n_splits_ : int
        Number of folds.
    multimetric_ : bool
        Whether the scores are named (a dict of scorers, or a callable that
        returns a dict), as in ``GridSearchCV``.
    scorer_ : callable or dict
        The scorer (:func:`~skrpca.log_likelihood_score` for
        ``scoring=None``, which scores as :meth:`RegularizedPCA.score`), or
        the dict of scorers.
    refit_time_ : float
        Seconds of the refit on all of ``X`` (if ``refit``).
    solver_ : str
        How the grid was solved: ``"dense"``, ``"krylov"``, ``"lanczos"`` or
        ``"arpack"`` (``"krylov"`` also when another solver took over for
        some problems).
    components_ : ndarray of shape (``n_components_``, n_features)
        Those of ``best_estimator_``, as are ``explained_variance_``,
        ``explained_variance_ratio_``, ``mean_``, ``prior_scale_``,
        ``noise_variance_``, ``n_constants_`` and ``laplacian_``.
    n_features_in_ : int
        Number of features seen during fit.
    feature_names_in_ : ndarray of shape (``n_features_in_``,)
        Names of features seen during fit, when ``X`` has string column
        names.

    See Also
    --------
    RegularizedPCA : One fit, for given ``mu`` and ``n_components``.
    sklearn.model_selection.GridSearchCV : The general search, over any
        parameter and any pipeline.

    Notes
    -----
    Use ``RegularizedPCACV`` to choose ``mu`` and ``n_components`` of a
    ``RegularizedPCA``; use ``GridSearchCV`` when the search spans other
    parameters or other steps of a pipeline (each of its fits is a plain,
    independent ``RegularizedPCA`` fit that shares only the ``Laplacian``'s
    factorization), as scikit-learn does with ``LassoCV`` and ``Lasso``.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import RegularizedPCACV
    >>> rng = np.random.default_rng(0)
    >>> t = np.linspace(0, 1, 60)
    >>> X = np.array([np.sin(2 * np.pi * (t - s)) for s in rng.uniform(size=12)])
    >>> X += 0.05 * rng.normal(size=X.shape)
    >>> search = RegularizedPCACV(n_components=(2, 4), mus=(0.0, 0.1), cv=3).fit(X)
    >>> search.best_params_
    {'mu': 0.1, 'n_components': 4}
    >>> search.transform(X).shape
    (12, 4)
    """

    # The parameters it shares with RegularizedPCA take that estimator's constraints.
    _parameter_constraints: dict = {
        "n_components": ["array-like", Interval(Integral, 1, None, closed="left")],
        "mus": ["array-like", Interval(Real, 0, None, closed="left")],
        "cv": ["cv_object"],
        "scoring": [None, str, callable, list, tuple, dict, set],
        "refit": ["boolean", str, callable],
        **{name: RegularizedPCA._parameter_constraints[name]
           for name in ("laplacian", "center", "keep_constants", "whiten", "solver", "tol",
                        "random_state", "verbose")},
    }

    def __init__(
        self,
        n_components=(10, 20, 50, 100),
        mus=(1e-3, 1e-2, 1e-1, 1.0, 10.0),
        *,
        laplacian=None,
        center=True,
        keep_constants=True,
        whiten=False,
        cv=None,
        scoring=None,
        refit=True,
        solver="auto",
        tol=0.0,
        random_state=None,
        verbose=0,
    ):
        self.n_components = n_components
        self.mus = mus
        self.laplacian = laplacian
        self.center = center
        self.keep_constants = keep_constants
        self.whiten = whiten
        self.cv = cv
        self.scoring = scoring
        self.refit = refit
        self.solver = solver
        self.tol = tol
        self.random_state = random_state
        self.verbose = verbose

    def _model(self, mu, n_components, verbose=0):
        return RegularizedPCA(
            n_components, mu=mu, laplacian=self.laplacian, center=self.center,
            keep_constants=self.keep_constants, whiten=self.whiten, solver=self.solver,
            tol=self.tol, random_state=self.random_state, verbose=verbose)

    def _fitted(self, mu, n_components, laplacian, values, Q, ratio, prepared, n_rows, used,
                verbose=0):
        """The :class:`RegularizedPCA` at ``mu`` of the solution ``values, Q``, as its
        fit on ``n_rows`` rows (``prepared`` by ``_prepare``) leaves it."""
        model = self._model(mu, n_components, verbose)
        model.n_features_in_ = laplacian.n_vertices
        if hasattr(self, "feature_names_in_"):
            model.feature_names_in_ = self.feature_names_in_
        mean, G, total, scale = prepared
        _set_fitted(model, laplacian, values, Q, ratio, mean, scale, n_rows, used, total,
                    data=G)
        return model

    def _check_grid(self, n_features):
        items = {}
        for name in ("n_components", "mus"):
            value = getattr(self, name)
            items[name] = np.ravel(np.array(value, dtype=object))
            if np.ndim(value) > 1 or any(isinstance(item, (bool, np.bool_))
                                         for item in items[name]):
                raise TypeError(
                    f"{name} must be a number or a 1-D sequence of numbers (not booleans), "
                    f"got {value!r}.")
        ns = np.asarray(self.n_components).ravel()
        if ns.size == 0:
            raise ValueError(
                f"n_components must be a non-empty sequence of int, got {self.n_components!r}.")
        if not all(isinstance(n, Integral) and not isinstance(n, bool) for n in ns.tolist()):
            raise TypeError(
                f"n_components must be a non-empty sequence of int, got {self.n_components!r}.")
        ns = [int(n) for n in ns.tolist()]
        if min(ns) < 1 or max(ns) > n_features:
            raise ValueError(
                f"every n_components must be between 1 and n_features={n_features}, "
                f"got {ns}.")
        try:
            mus = np.asarray(self.mus, dtype=float).ravel()
        except (TypeError, ValueError):
            mus = np.zeros(0)
        if mus.size == 0 or not np.all(np.isfinite(mus)) or np.any(mus < 0):
            raise ValueError(
                f"mus must be a non-empty sequence of finite values >= 0, got {self.mus!r}.")
        # The caller's integers stay integers of their own type (in params and
        # best_params_, as in GridSearchCV); other numbers are their floats.
        given = (list(self.mus.ravel()) if isinstance(self.mus, np.ndarray)
                 else items["mus"].tolist())
        return ns, [mu if isinstance(mu, Integral) else float(mu) for mu in given]

    @_fit_context(prefer_skip_nested_validation=True)
    @in_sized_pools
    def fit(self, X, y=None, groups=None):
        """Evaluate the grid on every fold, choose, and refit.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            One function on the vertices per row.
        y : array-like of shape (n_samples,), default=None
            Passed to the splitter ``cv`` (a stratified one needs it) and to
            the scorers with the held-out rows, as ``GridSearchCV`` does; the
            model does not use it.
        groups : array-like of shape (n_samples,), default=None
            Group labels for the folds (for example ``pose_groups``).

        Returns
        -------
        self : RegularizedPCACV
            The fitted estimator.
        """
        # Nothing of an earlier fit stays (best_score_ after a callable refit, the
        # best_estimator_ after refit=False).
        for name in [name for name in self.__dict__ if name.endswith("_")]:
            del self.__dict__[name]
        # The scorers see the caller's pandas data frame, as GridSearchCV's do (a Dask
        # one has no row indexing: they see the array its rows are read into).
        pandas = sys.modules.get("pandas")
        frame = X if pandas is not None and isinstance(X, pandas.DataFrame) else None
        X = _validate(self, X, reset=True, method="fit")
        n_samples, n_features = X.shape
        laplacian = _check_laplacian(self.laplacian, n_features)
        ns, mus = self._check_grid(n_features)
        n_max = max(ns)
        _check_scoring(self.scoring)
        if y is not None or groups is not None:
            _, y, groups = indexable(X, y, groups)  # sparse y as CSR, lengths checked
        splits = _check_splits(list(check_cv(self.cv, y).split(X, y, groups)), n_samples)
        if self.laplacian is not None:
            _warn_if_poses_are_split(X, laplacian, splits)
        scorers = _scorers(self.scoring)
        # What score() scores with, as fitted (a copy of a dict the caller may change).
        self._scoring = (dict(self.scoring) if isinstance(self.scoring, dict)
                         else self.scoring, self.refit)
        if isinstance(self.scoring, dict) and not callable(self.refit) and not (
                isinstance(self.refit, str) and self.refit in scorers):
            _check_refit(self.refit, scorers)  # before the grid, as GridSearchCV does
        log = _Log(type(self).__name__, self.verbose)
        log.operator(laplacian)
        with log.stage(lambda: f"set-up ({grid.solver})"):
            grid = _Grid(self, laplacian, X, n_max, frame=frame, y=y)

        candidates = [(mu, n) for mu in mus for n in ns]
        scores = {}
        fit_times = np.zeros((len(splits), len(candidates)))
        score_times = np.zeros_like(fit_times)
        tic_grid = time.perf_counter()
        for k, (train, test) in enumerate(splits):
            if not test.size:
                continue  # its scores stay NaN
            prepared = _prepare(X[train], laplacian, self.center)
            # The largest mu first: its problem needs the most of the shared basis,
            # which then serves the others at one size.
            for i in sorted(range(len(mus)), key=lambda i: -float(mus[i])):
                mu = mus[i]
                tic = time.perf_counter()
                solution = grid.solve(prepared, train, mu, n_max)
                elapsed = time.perf_counter() - tic
                log(f"fold {k}, mu = {mu:g}: {elapsed:.2f} s ({solution[2]})", level=2)
                columns = slice(i * len(ns), (i + 1) * len(ns))
                fit_times[k, columns] = elapsed
                tic = time.perf_counter()
                for name, values in grid.scores(solution, prepared, X, train, test, mu, ns,
                                                scorers).items():
                    scores.setdefault(name, np.full_like(fit_times, np.nan))[k, columns] = values
                score_times[k, columns] = (time.perf_counter() - tic) / len(ns)

        log(f"{len(splits)} folds x {len(mus)} mu x {len(ns)} n_components: "
            f"{time.perf_counter() - tic_grid:.2f} s")
        self.cv_results_ = _results(candidates, scores, fit_times, score_times)
        self.n_splits_ = len(splits)
        self.solver_ = grid.solver
        # Named scores (a dict of scorers, or a callable that returns a dict) are
        # chosen from by name, as in GridSearchCV; a single score is "score".
        self.multimetric_ = isinstance(self.scoring, dict) or grid.named_scores
        self.scorer_ = log_likelihood_score if self.scoring is None else self._scoring[0]
        chosen = True
        if callable(self.refit):
            # As in GridSearchCV: the callable chooses from cv_results_, and there is no
            # best_score_.
            self.best_index_ = _check_index(self.refit(self.cv_results_), len(candidates))
        else:
            key = self.refit if self.multimetric_ else "score"
            if self.multimetric_ and not (isinstance(key, str) and key in scores):
                _check_refit(self.refit, scores)
                chosen = False
            if chosen:
                self.best_index_ = int(np.argmin(self.cv_results_[f"rank_test_{key}"]))
                self.best_score_ = float(
                    self.cv_results_[f"mean_test_{key}"][self.best_index_])
        if chosen:
            self.mu_, self.n_components_ = candidates[self.best_index_]
            self.best_params_ = {"mu": self.mu_, "n_components": self.n_components_}
        if self.refit and chosen:
            tic = time.perf_counter()
            prepared = _prepare(X, laplacian, self.center)
            with log.stage(lambda: f"refit, mu = {self.mu_:g}, {self.n_components_} "
                                   f"components ({used})"):
                values, Q, used = _dense_parts(
                    grid.solve(prepared, np.arange(n_samples), self.mu_, self.n_components_))
            _, G, total, _ = prepared
            self.best_estimator_ = self._fitted(
                self.mu_, self.n_components_, laplacian, values, Q,
                _variance_ratio(Q, G, total), prepared, n_samples, used, self.verbose)
            self.refit_time_ = time.perf_counter() - tic
        return self

    # --- the refit model's interface ---------------------------------------------------
    def _best(self):
        if "cv_results_" in self.__dict__ and "best_estimator_" not in self.__dict__:
            raise NotFittedError(_NO_MODEL.format(type(self).__name__))
        check_is_fitted(self, "best_estimator_")
        return self.best_estimator_

    def transform(self, X):
        """Coordinates of ``X`` in the chosen basis (see :meth:`RegularizedPCA.transform`).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)

        Returns
        -------
        X_new : ndarray of shape (n_samples, ``n_components_``)
        """
        return self._best().transform(X)

    def inverse_transform(self, X):
        """Functions with the given coordinates (see :meth:`RegularizedPCA.inverse_transform`).

        Parameters
        ----------
        X : array-like of shape (n_samples, ``n_components_``)

        Returns
        -------
        X_original : ndarray of shape (n_samples, n_features)
        """
        return self._best().inverse_transform(X)

    def get_feature_names_out(self, input_features=None):
        """Names of the chosen model's output features: ``regularizedpcacv0``, ... .

        Parameters
        ----------
        input_features : None
            Ignored (as by :class:`sklearn.decomposition.PCA`).

        Returns
        -------
        feature_names_out : ndarray of str
        """
        self._best()  # refit=False keeps no model: say so, not "not fitted"
        return super().get_feature_names_out(input_features)

    def score_samples(self, X):
        """Per-sample score of the chosen model (see :meth:`RegularizedPCA.score_samples`).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)

        Returns
        -------
        scores : ndarray of shape (n_samples,)
        """
        return self._best().score_samples(X)

    def score(self, X, y=None):
        """Score of the chosen model on ``X``, as ``GridSearchCV.score`` gives it.

        The scorer of ``scoring`` where one is given (of a dict, or of a
        callable's dict of scores, the one ``refit`` names), otherwise
        :meth:`RegularizedPCA.score` (the log-likelihood), which is also the
        score where a callable ``refit`` chose among named scores.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,), default=None
            Passed to the scorer, as ``GridSearchCV.score`` does; the model
            does not use it.

        Returns
        -------
        score : float
        """
        best = self._best()
        # As fitted, whatever set_params changed since.
        scoring, refit = getattr(self, "_scoring", (self.scoring, self.refit))
        named = isinstance(refit, str)
        targets = () if y is None else (y,)
        if scoring is None:
            return best.score(X)
        if isinstance(scoring, dict):
            return scoring[refit](best, X, *targets) if named else best.score(X)
        value = scoring(best, X, *targets)
        if not isinstance(value, dict):
            return value
        if named and refit in value:
            return value[refit]
        return best.score(X)

    def complete(self, X, *, return_std=False, covariance="exact", noise_variance=0.0):
        """Posterior mean of missing entries under the chosen model (see
        :meth:`RegularizedPCA.complete`).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions with ``NaN`` where a value is not observed.
        return_std : bool, default=False
            Also return the posterior standard deviation of each entry.
        covariance : {"exact", "truncated"}, default="exact"
            The Gaussian to condition.
        noise_variance : float, default=0.0
            Variance of independent noise on each observed entry.

        Returns
        -------
        X_completed : ndarray of shape (n_samples, n_features)
        X_std : ndarray of shape (n_samples, n_features)
            Only with ``return_std=True``.
        """
        return self._best().complete(X, return_std=return_std, covariance=covariance,
                                     noise_variance=noise_variance)

    def sample_completions(self, X, n_draws=1, *, noise_variance=0.0, random_state=None):
        """Draws of every row of ``X`` from its posterior under the chosen model (see
        :meth:`RegularizedPCA.sample_completions`).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Functions with ``NaN`` where a value is not observed.
        n_draws : int, default=1
        noise_variance : float, default=0.0
        random_state : int, RandomState instance or None, default=None

        Returns
        -------
        draws : ndarray of shape (n_draws, n_samples, n_features)
        """
        return self._best().sample_completions(X, n_draws, noise_variance=noise_variance,
                                               random_state=random_state)

    def sample(self, n_samples=1, random_state=None):
        """Draw functions from the chosen model (see :meth:`RegularizedPCA.sample`).

        Parameters
        ----------
        n_samples : int, default=1
        random_state : int, RandomState instance or None, default=None

        Returns
        -------
        X : ndarray of shape (n_samples, n_features)
        """
        return self._best().sample(n_samples, random_state=random_state)

    def __getattr__(self, name):
        # The fitted attributes of the chosen model, as RidgeCV exposes coef_.
        if name in _FORWARDED and "best_estimator_" in self.__dict__:
            return getattr(self.__dict__["best_estimator_"], name)
        if name in _FORWARDED and "cv_results_" in self.__dict__:
            raise AttributeError(_NO_MODEL.format(type(self).__name__))
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def _n_features_out(self):
        return self._best().components_.shape[0]

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.transformer_tags.preserves_dtype = ["float64", "float32"]
        return tags


_FORWARDED = {"components_", "explained_variance_", "explained_variance_ratio_", "mean_",
              "prior_scale_", "laplacian_", "noise_variance_", "n_constants_"}

_NO_MODEL = (
    "This {0} was fitted with refit=False, which keeps no model: cv_results_ (and "
    "best_params_ with one score) but no best_estimator_. It cannot transform, score, "
    "complete or sample, nor give the chosen model's components_ and other fitted "
    "attributes. Fit it with refit=True, or fit RegularizedPCA with best_params_.")


# The held-out residual ||y||^2 - ||z||^2 is formed instead where it is below this
# fraction of ||y||^2 (the difference keeps about half of its digits at 1e-8).
_CANCELLED = 1e-8


class _Grid:
    """The solver of a grid: every fold and ``mu`` of one ``RegularizedPCACV`` fit."""

    def __init__(self, search, laplacian, X, n_max, *, frame=None, y=None):
        self.search = search
        # What scorers other than the two computed here are given: the held-out rows
        # of the caller's data frame (if X was one) and of y.
        self.frame, self.y = frame, y
        self.laplacian = laplacian
        self.rng = check_random_state(search.random_state)
        n_features = X.shape[1]
        self.sqrt_mass = np.sqrt(laplacian.mass)
        rows = (X.astype(np.float64, copy=False) * self.sqrt_mass).T  # symmetric frame
        solver = search.solver
        if solver == "auto":
            solver = _solvers.choose_solver(n_features, n_max, "auto")
            if solver == "lanczos" and _solvers.krylov_fits(
                    n_features, n_max, X.shape[0] + _solvers.N_RANDOM):
                solver = "krylov"
        self.solver = solver
        self.basis = None
        if solver == "krylov":
            start = _solvers.krylov_start(laplacian, rows, _solvers.N_RANDOM, self.rng)
            self.basis = _solvers.KrylovBasis(
                laplacian, start, constants=search.keep_constants,
                capacity=_solvers.krylov_capacity(n_features, n_max), rows=rows,
                verbose=search.verbose)
        self.selection = None
        self.named_scores = False  # whether the scoring callable gave a dict of scores
        self.eig = _single_fit_eig(laplacian, None, search.tol, self.rng,
                                   search.keep_constants, verbose=search.verbose)

    def _eig(self, G, t, n, forced):
        if self.basis is not None and n < self.laplacian.n_vertices - 1:
            data = self.selection if G is not None else None
            result = self.basis.solve(data, t, n, forced, self.search.tol, dense=False)
            if result is not None:
                return (*result, "krylov")
        # The grid's basis is krylov's: where it cannot, lanczos, then ARPACK.
        solver = "lanczos" if self.solver == "krylov" else self.solver
        return self.eig(solver, G, t, n, forced, asked=self.solver)

    def solve(self, prepared, rows, mu, n):
        """The components of the training ``rows`` (indices into ``X``) at ``mu``."""
        _, G, _, scale = prepared
        self.selection = _solvers.RowSelection(rows, self.search.center)
        return _solvers.solve_problem(
            self.laplacian, G, _check_prior_weight(mu, scale), n, mu_zero=mu == 0,
            keep_constants=self.search.keep_constants, eig=self._eig, label=self.solver)

    def _held_out(self, X, test, mean):
        """The held-out rows less ``mean``, in the symmetric frame, as columns."""
        return ((X[test].astype(np.float64, copy=False) - mean) * self.sqrt_mass).T

    def _coordinates(self, solution, mean, X, train, test):
        """``||A^(1/2)(x - mean)||^2`` of the held-out rows and their coordinates along
        the components, from the coordinates in the basis where it has them."""
        Y = self._held_out(X, test, mean)
        squared = np.einsum("ij,ij->j", Y, Y)
        blocks = []
        for part in solution[1]:
            if isinstance(part, _solvers.InBasis):
                # B^T Y from the basis' coordinates of every row of X: no product
                # with B (the mean is that of the training rows).
                coordinates = self.basis.row_coordinates()
                BtY = coordinates[:, test]
                if self.search.center:
                    BtY = BtY - coordinates[:, train].mean(axis=1, keepdims=True)
                blocks.append(part.project(BtY))
            elif part.shape[1]:
                blocks.append(part.T @ Y)
        Z = np.vstack(blocks).T if blocks else np.zeros((Y.shape[1], 0))
        return squared, Z

    def scores(self, solution, prepared, X, train, test, mu, ns, scorers):
        """Held-out scores of the leading ``n`` components, for each ``n`` in ``ns``:
        ``{name: [score for n in ns]}`` for each of ``scorers`` (see :func:`_scorers`)."""
        coordinates = []

        def held_out():
            if not coordinates:
                coordinates.append(self._coordinates(solution, prepared[0], X, train, test))
            return coordinates[0]

        out, others = {}, {}
        for name, scorer in scorers.items():
            if scorer is None or scorer is log_likelihood_score:
                out[name] = self._log_likelihoods(held_out(), solution, prepared, mu, ns)
            elif scorer is generalization_score:
                # The A-weighted residual of orthonormal components is what they leave
                # of ||A^(1/2)(x - mean)||^2: no components formed.
                squared, Z = held_out()
                residual = squared[:, np.newaxis] - np.cumsum(Z**2, axis=1)[:, np.array(ns) - 1]
                if np.any(residual < _CANCELLED * squared[:, np.newaxis]):
                    # Rows the components reconstruct to a part in 1e8 or better: the
                    # difference has lost its digits, and the residual is formed.
                    residual = self._residuals(solution, prepared[0], X, test, ns)
                area = self.laplacian.mass.sum()
                out[name] = [float(-np.mean(np.sqrt(np.maximum(residual[:, i], 0.0) / area)))
                             for i in range(len(ns))]
            else:
                others[name] = scorer
        if others:
            out.update(self._fitted_scores(solution, prepared, X, train, test, mu, ns, others))
        return out

    def _residuals(self, solution, mean, X, test, ns):
        """``||A^(1/2)(x - mean)||^2`` less its projection on the leading ``n``
        components, formed (n_test, len(ns))."""
        Y = self._held_out(X, test, mean)
        components = _solvers.stack(solution[1])
        Z = components.T @ Y
        out = np.empty((Y.shape[1], len(ns)))
        for i, n in enumerate(ns):
            left = Y - components[:, :n] @ Z[:n]
            out[:, i] = np.einsum("ij,ij->j", left, left)
        return out

    def _log_likelihoods(self, held_out, solution, prepared, mu, ns):
        """The mean log-likelihood of the held-out rows, from their coordinates along
        the components."""
        squared, Z = held_out
        values = np.maximum(solution[0], 0.0)
        _, _, total, scale = prepared
        scores = []
        for n in ns:
            noise = _noise_variance(self.laplacian, mu * scale, total, values[:n])
            if noise == 0 and not np.any(values[:n] > 0):
                # A point mass (no variance, no prior) has no likelihood: the
                # fitted model's score raises, and GridSearchCV scores it NaN.
                warnings.warn(
                    f"mu={mu}, n_components={n}: the training rows of a fold have no "
                    "variance and mu=0 gives no prior, so the model has no likelihood; "
                    "its score is NaN.", UserWarning, stacklevel=5)
                scores.append(np.nan)
                continue
            variances, noise = _model_variances(values[:n], noise)
            scores.append(float(np.mean(_log_likelihood(
                squared, Z[:, :n], variances, noise, self.laplacian))))
        return scores

    def _fitted_scores(self, solution, prepared, X, train, test, mu, ns, scorers):
        """Scores of other scorers, called on a fitted model per ``n`` (with the
        held-out ``y``, where there is one)."""
        X_test = X[test] if self.frame is None else _safe_indexing(self.frame, test)
        held_out = () if self.y is None else (_safe_indexing(self.y, test),)
        values, Q, used = _dense_parts(solution)
        _, G, total, _ = prepared
        ratio = _variance_ratio(Q, G, total)
        out = {}
        for j, n in enumerate(ns):
            model = self.search._fitted(mu, n, self.laplacian, values[:n], Q[:, :n],
                                        ratio[:n], prepared, len(train), used)
            for name, scorer in scorers.items():
                result = scorer(model, X_test, *held_out)
                # One callable (the whole scoring) of several metrics gives them their
                # own names; a scorer of a dict gives one number.
                named = isinstance(result, dict) and callable(self.search.scoring)
                self.named_scores |= named
                for key, value in (result.items() if named else [(name, result)]):
                    out.setdefault(key, [0.0] * len(ns))[j] = _number(value, name)
        return out


def _check_index(index, n_candidates):
    """The candidate a refit callable chose, or an error saying what it returned."""
    if not isinstance(index, Integral) or isinstance(index, bool):
        raise TypeError(f"refit (a callable) must return the index of a candidate in "
                        f"cv_results_, an int; got {index!r}.")
    if not 0 <= index < n_candidates:
        raise IndexError(f"refit (a callable) returned {index}, not the index of one of the "
                         f"{n_candidates} candidates (0 to {n_candidates - 1}).")
    return int(index)


def _number(value, name):
    """A scorer's value as a float, or an error naming the scorer."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"scorer {name!r} must return a number, got {value!r}.") from None


def _scorers(scoring):
    """``scoring`` as ``{name: scorer}``: ``None`` is the log-likelihood, under the
    name ``"score"`` as is a single callable."""
    if scoring is None or callable(scoring):
        return {"score": scoring}
    bad = {name: value for name, value in scoring.items() if not callable(value)}
    if bad:
        raise TypeError("every scorer of a scoring dict must be a callable(estimator, X, "
                        f"y=None); got {bad!r}.")
    if not scoring:
        raise ValueError("scoring is an empty dict; expected at least one scorer.")
    return dict(scoring)


def _check_refit(refit, names):
    """Refuse a ``refit`` that names none of the scores ``names`` (False passes)."""
    if not (isinstance(refit, (bool, np.bool_)) and not refit):
        raise ValueError(f"with named scores, refit must be False, a callable or one of "
                         f"{sorted(names)}, got {refit!r}.")


def _results(candidates, scores, fit_times, score_times):
    """``cv_results_`` in GridSearchCV's layout."""
    results = {
        "mean_fit_time": fit_times.mean(axis=0),
        "std_fit_time": fit_times.std(axis=0),
        "mean_score_time": score_times.mean(axis=0),
        "std_score_time": score_times.std(axis=0),
    }
    for name, key in (("mu", 0), ("n_components", 1)):
        # Of the values' own dtype, as GridSearchCV gives numbers.
        values = np.array([c[key] for c in candidates])
        results[f"param_{name}"] = np.ma.MaskedArray(values, mask=np.zeros(len(values), bool))
    results["params"] = [{"mu": mu, "n_components": n} for mu, n in candidates]
    for name, table in scores.items():
        for k, row in enumerate(table):
            results[f"split{k}_test_{name}"] = row
        mean = table.mean(axis=0)
        results[f"mean_test_{name}"] = mean
        results[f"std_test_{name}"] = table.std(axis=0)
        results[f"rank_test_{name}"] = _rank(mean)
    return results


def _rank(mean):
    """Ranks of the mean scores, NaN tied last (all first if all NaN), as in GridSearchCV."""
    nan = np.isnan(mean)
    if nan.all():
        return np.ones(mean.shape, dtype=np.int32)
    return rankdata(-np.where(nan, np.nanmin(mean) - 1, mean), method="min").astype(np.int32)


def _check_scoring(scoring):
    """Refuse scikit-learn's named scorers, which compare predictions with targets ``y``."""
    if isinstance(scoring, (list, tuple, set)) and not any(
            isinstance(value, str) for value in scoring):
        raise ValueError(
            f"scoring={scoring!r}: a list of callables has no names for the scores; pass a "
            "dict of them, {name: callable(estimator, X, y=None)}, as GridSearchCV asks.")
    if isinstance(scoring, dict):
        names = [value for value in scoring.values() if isinstance(value, str)]
    elif isinstance(scoring, (str, list, tuple, set)):
        names = [scoring]
    else:
        return
    if names:
        raise ValueError(
            f"scoring={scoring!r}: the scorers scikit-learn names compare predictions with "
            "targets y, and a RegularizedPCA makes no predictions. Use scoring=None (the "
            "log-likelihood of RegularizedPCA.score), a scorer of skrpca "
            "(generalization_score, explained_variance_score, specificity_score), a "
            "callable(estimator, X, y=None) that returns a float or a dict of floats, or a "
            "dict of such callables.")


def _check_splits(splits, n_samples):
    """The folds as arrays of row indices; an error for folds that cannot be fitted."""
    if not splits:
        raise ValueError("cv gives no folds; expected at least one (train, test) split.")
    checked = []
    for k, split in enumerate(splits):
        try:
            train, test = split
        except (TypeError, ValueError):
            raise ValueError(
                f"fold {k} of cv is not a (train, test) pair of row indices.") from None
        train = _fold_rows(train, n_samples, f"the training rows of fold {k} of cv")
        test = _fold_rows(test, n_samples, f"the test rows of fold {k} of cv")
        if not train.size:
            raise ValueError(
                f"fold {k} of cv has no training rows, and RegularizedPCA cannot be fitted "
                "on 0 samples; expected at least one training row in every fold.")
        checked.append((train, test))
    empty = [k for k, (_, test) in enumerate(checked) if not test.size]
    if len(empty) == len(checked):
        raise ValueError("no fold of cv has test rows, so no candidate can be scored; "
                         "expected at least one test row in some fold.")
    if empty:
        warnings.warn(
            f"fold{'s' * (len(empty) > 1)} {', '.join(map(str, empty))} of cv "
            f"{'have' if len(empty) > 1 else 'has'} no test rows: the scores there are NaN, "
            "and so is the mean test score of every candidate, of which the first is taken "
            "as the best. Expected at least one test row in every fold.", UserWarning,
            stacklevel=4)
    return checked


def _fold_rows(rows, n_samples, name):
    """``rows`` of a fold (indices, negative ones counted from the end, or a boolean
    mask of the ``n_samples`` rows) as an array of indices; an error naming ``name``
    for anything else."""
    rows = np.asarray(rows)
    if rows.size == 0:
        return np.zeros(0, dtype=np.intp)
    if rows.dtype == bool and rows.shape == (n_samples,):
        return np.flatnonzero(rows)
    if rows.ndim != 1 or rows.dtype.kind not in "iu":
        raise ValueError(
            f"{name} must be a 1-D array of row indices (or a boolean mask of the "
            f"{n_samples} rows), got shape {rows.shape} of dtype {rows.dtype}.")
    outside = rows[(rows < -n_samples) | (rows >= n_samples)]
    if outside.size:
        raise ValueError(
            f"{name} must be indices of the {n_samples} rows of X, got {outside[:5].tolist()}.")
    return np.arange(n_samples)[rows]


def _warn_if_poses_are_split(X, laplacian, splits):
    """Warn when folds split the rows of a pose that ``X`` looks like it holds.

    The rows ``3p, 3p + 1, 3p + 2`` look like the coordinates ``x, y, z`` of pose ``p`` of
    the laplacian's surface when, for every ``p``: the Dirichlet energy of the three rows is
    about twice the surface's area, no direction holding more than about the area (the
    energy of a surface's coordinate functions is twice its area, at most the area in any
    direction), and the lengths of the edges of the laplacian's graph are those of pose 0
    (poses are near-isometric). There must be two poses at least.
    """
    n_samples = X.shape[0]
    if n_samples % 3 or n_samples < 6:
        return
    where = np.zeros((len(splits), n_samples), dtype=np.int8)
    for k, (train, test) in enumerate(splits):
        where[k, train], where[k, test] = 1, 2
    triples = where.reshape(len(splits), -1, 3)
    if not np.any((triples == 1).any(axis=2) & (triples == 2).any(axis=2)):
        return
    area = float(laplacian.mass.sum())
    upper = laplacian.stiffness.tocoo()
    edges = upper.row < upper.col
    heads, tails = upper.row[edges], upper.col[edges]
    reference = None
    for pose in X.reshape(-1, 3, X.shape[1]):
        pose = pose.astype(np.float64)
        with np.errstate(all="ignore"):  # data far from the surface's units overflow
            gram = pose @ (laplacian.stiffness @ pose.T)
        if not np.all(np.isfinite(gram)):
            return
        energy = np.linalg.eigvalsh(gram)
        if not (3 / 4 <= energy.sum() / (2 * area) <= 4 / 3 and energy[-1] <= 4 / 3 * area):
            return
        lengths = np.linalg.norm(pose[:, heads] - pose[:, tails], axis=0)
        if reference is None:
            reference = lengths
        elif np.median(np.abs(lengths - reference) /
                       np.maximum(lengths + reference, np.finfo(float).tiny)) > 0.05:
            return
    n_poses = n_samples // 3
    warnings.warn(
        f"the rows of X look like the x, y, z coordinates of {n_poses} poses of the "
        "laplacian's surface (rows 3p, 3p + 1, 3p + 2 of pose p), and the folds of cv split "
        "the rows of a pose between training and test, where they are not independent. "
        f"Pass groups=pose_groups({n_poses}) to fit with cv=GroupKFold(n_splits).",
        UserWarning, stacklevel=4)
