"""Scorers for shape models, usable as ``scoring=`` in model selection.

Each takes ``(estimator, X, y=None)`` like a scikit-learn scorer, where
``estimator`` is a fitted :class:`~skrpca.RegularizedPCA` (or a pipeline
ending in one, for the scorers that only need ``transform`` and
``inverse_transform``), and returns a number where higher is better. The
three measures are those used to compare statistical shape models (Davies,
Twining & Taylor, 2008): how well the model represents unseen shapes
(generalization), how much of their variance it holds (compactness), and
how much what it generates looks like real shapes (specificity).
:func:`completion_score` measures how well the model fills hidden parts.
"""

from numbers import Real

import numpy as np
from scipy.sparse.csgraph import breadth_first_order
from sklearn.utils.validation import check_is_fitted, validate_data

from . import _data
from ._estimator import RegularizedPCA, _error_norms
from ._laplacian import Laplacian
from ._validation import check_int

__all__ = ["log_likelihood_score", "generalization_score", "explained_variance_score",
           "specificity_score", "completion_score", "completion_mask"]


def _chosen(estimator):
    """The model a fitted search chose (a scorer of a nested cross-validation scores
    it, as the search's own score() does), or ``estimator`` itself."""
    if isinstance(estimator, RegularizedPCA):
        return estimator
    if not hasattr(estimator, "cv_results_"):
        if hasattr(estimator, "cv") and hasattr(estimator, "refit"):
            # A search not fitted yet: what check_is_fitted says of it, not a TypeError
            # about its class.
            check_is_fitted(estimator)
        return estimator
    if not hasattr(estimator, "best_estimator_"):
        raise ValueError(
            f"this {type(estimator).__name__} was fitted with refit=False, which keeps "
            "no model to score; fit it with refit=True.")
    return estimator.best_estimator_


def _final_step(estimator, X):
    """The RegularizedPCA at the end of a pipeline (or of the one a fitted search chose),
    and ``X`` as it reaches it."""
    estimator = _chosen(estimator)
    final = estimator
    if hasattr(estimator, "steps"):
        final = _chosen(estimator[-1])
        if len(estimator.steps) > 1:
            X = estimator[:-1].transform(X)
    if not isinstance(final, RegularizedPCA):
        raise TypeError(
            f"expected a fitted RegularizedPCA (or a pipeline ending in one, or a fitted "
            f"search over one), got {type(final).__name__}."
        )
    check_is_fitted(final)
    return final, X


def _complete_rows(model, X, why=""):
    """``X`` as float64 rows of the model's features, finite, at least one."""
    original = X
    if np.iscomplexobj(X):
        raise TypeError(f"X must be real, got complex dtype {np.asarray(X).dtype}.")
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != model.n_features_in_ or X.shape[0] == 0:
        raise ValueError(
            f"X must have shape (n_samples, {model.n_features_in_}) with n_samples >= 1, "
            f"got {X.shape}.")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"X must be complete (finite){why}; it has NaN or infinite "
                         "entries.")
    if hasattr(original, "columns"):
        # A data frame's columns named as the model's, in its order, as transform asks.
        validate_data(model, original, reset=False)
    return X


def _weighted_squared_norms(rows, mass):
    return (rows**2) @ mass


def log_likelihood_score(estimator, X, y=None):
    """The mean log-likelihood of ``X`` under the model: :meth:`RegularizedPCA.score`.

    The default score of :class:`~skrpca.RegularizedPCACV` and of
    ``GridSearchCV``, as a scorer, to name it beside others in a ``scoring``
    dict.

    Parameters
    ----------
    estimator : RegularizedPCA or Pipeline ending in one
        Fitted; or a fitted search over one (:class:`~skrpca.RegularizedPCACV`,
        ``GridSearchCV``), scored as the model it chose.
    X : array-like of shape (n_samples, n_features)
        Held-out functions.
    y : None
        Ignored.

    Returns
    -------
    score : float
        ``estimator.score(X)``.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import RegularizedPCA, log_likelihood_score
    >>> X = np.random.default_rng(0).normal(size=(6, 20))
    >>> model = RegularizedPCA(3, mu=0.1).fit(X)
    >>> log_likelihood_score(model, X) == model.score(X)
    True
    """
    model, X = _final_step(estimator, X)
    return float(model.score(X))


def generalization_score(estimator, X, y=None):
    """Minus the mean A-weighted RMS reconstruction error of ``X``.

    For each row ``x`` the error is ``sqrt(sum_v mass_v (x_v - x_hat_v)^2 /
    area)``, in the units of ``X`` (for coordinate functions, a length), where
    ``x_hat = inverse_transform(transform(x))``. Unlike
    :meth:`RegularizedPCA.score` (a log-likelihood), it measures the
    reconstruction alone, in units that compare across surfaces.

    Parameters
    ----------
    estimator : RegularizedPCA or Pipeline ending in one
        Fitted; or a fitted search over one (:class:`~skrpca.RegularizedPCACV`,
        ``GridSearchCV``), scored as the model it chose.
    X : array-like of shape (n_samples, n_features)
        Held-out functions.
    y : None
        Ignored.

    Returns
    -------
    score : float
        ``-mean(rms_error)``; 0 is a perfect reconstruction.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import RegularizedPCA, generalization_score
    >>> X = np.random.default_rng(0).normal(size=(6, 20))
    >>> model = RegularizedPCA(6, mu=0.0, center=False).fit(X)
    >>> abs(generalization_score(model, X)) < 1e-12
    True
    """
    model, X = _final_step(estimator, X)
    errors = _error_norms(model, X) / np.sqrt(model.laplacian_.mass.sum())
    return float(-np.mean(errors))


def explained_variance_score(estimator, X, y=None):
    """Fraction of the A-weighted variance of ``X`` about the model mean that the basis holds.

    ``1 - sum_i ||x_i - x_hat_i||_A^2 / sum_i ||x_i - mean_||_A^2`` (the
    compactness of the model, measured on ``X``): 1 when every row lies in
    the span of the components, 0 when the model explains nothing beyond its
    mean.

    Parameters
    ----------
    estimator : RegularizedPCA or Pipeline ending in one
        Fitted; or a fitted search over one (:class:`~skrpca.RegularizedPCACV`,
        ``GridSearchCV``), scored as the model it chose.
    X : array-like of shape (n_samples, n_features)
        Functions, held out or not.
    y : None
        Ignored.

    Returns
    -------
    score : float

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import RegularizedPCA, explained_variance_score
    >>> X = np.random.default_rng(0).normal(size=(6, 20))
    >>> model = RegularizedPCA(3, mu=0.0).fit(X)
    >>> 0 < explained_variance_score(model, X) < 1
    True
    """
    model, X = _final_step(estimator, X)
    residual = _error_norms(model, X)
    X = np.asarray(X, dtype=np.float64)
    total = _data.weighted_norms(X - model.mean_, model.laplacian_.mass)
    # Both sums of squares in units of the largest norm, which keep them in range.
    unit = max(float(total.max(initial=0.0)), float(residual.max(initial=0.0)))
    if unit == 0:
        return 1.0
    if not np.isfinite(unit):
        raise ValueError(
            "the A-weighted norms of X - mean_ are past the range of float64 numbers; "
            "fit and score X in smaller units (a constant factor).")
    residual, total = np.sum((residual / unit) ** 2), np.sum((total / unit) ** 2)
    if total == 0:
        return 0.0
    return float(1.0 - residual / total)


def specificity_score(estimator, X, y=None, *, n_draws=200, random_state=0):
    """Minus the mean A-weighted RMS distance from model draws to the nearest row of ``X``.

    Draws ``n_draws`` functions from the model
    (:meth:`RegularizedPCA.sample`) and averages, over the draws,
    the RMS distance (as in :func:`generalization_score`) to the closest row
    of ``X``. A specific model generates only functions like the real ones.
    Pass it to model selection with :func:`functools.partial` to change
    ``n_draws`` or ``random_state``.

    Parameters
    ----------
    estimator : RegularizedPCA or Pipeline ending in one
        Fitted; or a fitted search over one (:class:`~skrpca.RegularizedPCACV`,
        ``GridSearchCV``), scored as the model it chose.
    X : array-like of shape (n_samples, n_features)
        Real functions (training or held out).
    y : None
        Ignored.
    n_draws : int, default=200
        Number of functions drawn from the model.
    random_state : int, RandomState instance or None, default=0
        Seeds the draws.

    Returns
    -------
    score : float
        ``-mean(distance)``; higher is more specific.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import RegularizedPCA, specificity_score
    >>> X = np.random.default_rng(0).normal(size=(8, 20))
    >>> model = RegularizedPCA(3, mu=0.0).fit(X)
    >>> specificity_score(model, X) < 0
    True
    """
    model, X = _final_step(estimator, X)
    n_draws = check_int(n_draws, "n_draws", minimum=1)
    X = _complete_rows(model, X)
    draws = model.sample(n_draws, random_state=random_state)
    mass = model.laplacian_.mass
    # In units of a power of two that brings the largest entry near 1 (exact), where
    # the squares below stay in range; the distances are scaled back.
    k = _data.power_of_two(max(float(np.abs(draws).max()), float(np.abs(X).max())))
    draws, X = np.ldexp(draws, k), np.ldexp(X, k)
    # ||d - x||_A^2 = ||d||_A^2 - 2 d^T A x + ||x||_A^2, for all pairs at once.
    squared = (_weighted_squared_norms(draws, mass)[:, None] - 2 * (draws * mass) @ X.T
               + _weighted_squared_norms(X, mass)[None, :])
    nearest = np.sqrt(np.maximum(squared.min(axis=1), 0.0) / mass.sum())
    return float(-np.ldexp(nearest, -k).mean())


def completion_mask(laplacian, n_groups, *, fraction=0.15, random_state=0):
    """The patches that :func:`completion_score` hides, one per group of rows.

    For each group a vertex is drawn uniformly (``numpy.random.default_rng
    (random_state).integers``, one draw per group in order) and the patch is
    the ``round(fraction * n_vertices)`` vertices nearest to it in hops over
    the edges of the stiffness (breadth-first order from it), or its whole
    connected piece if that is smaller.

    Parameters
    ----------
    laplacian : Laplacian
    n_groups : int
    fraction : float, default=0.15
        In ``(0, 1)``.
    random_state : int, default=0

    Returns
    -------
    mask : ndarray of bool, shape (n_groups, n_vertices)
        True on the hidden vertices.

    Examples
    --------
    >>> from skrpca import completion_mask, path_laplacian
    >>> completion_mask(path_laplacian(10), 1, fraction=0.3, random_state=0).astype(int)
    array([[0, 0, 0, 0, 0, 0, 0, 1, 1, 1]])
    """
    if not isinstance(laplacian, Laplacian):
        raise TypeError(f"laplacian must be a Laplacian, got {type(laplacian).__name__}.")
    n_groups = check_int(n_groups, "n_groups", minimum=0)
    if (not isinstance(fraction, Real) or isinstance(fraction, bool)
            or not 0 < fraction < 1):
        raise ValueError(f"fraction must be a number in (0, 1), got {fraction!r}.")
    n_vertices = laplacian.n_vertices
    size = max(1, int(round(fraction * n_vertices)))
    rng = np.random.default_rng(random_state)
    stiffness = laplacian.stiffness.tocsr()
    mask = np.zeros((n_groups, n_vertices), dtype=bool)
    for group, center in enumerate(rng.integers(0, n_vertices, size=n_groups)):
        order = breadth_first_order(stiffness, int(center), directed=False,
                                    return_predecessors=False)
        mask[group, order[:size]] = True
    return mask


def completion_score(estimator, X, y=None, *, rows_per_shape=1, fraction=0.15,
                     random_state=0, covariance="exact"):
    """Minus the mean RMS error of :meth:`RegularizedPCA.complete` on hidden patches of ``X``.

    Each group of ``rows_per_shape`` consecutive rows (3 for the x, y, z
    rows of a pose from :func:`~skrpca.poses_to_samples`) gets one patch of
    ``fraction`` of the vertices hidden (the seeded rule of
    :func:`completion_mask`: the vertices nearest, in hops over the mesh, to
    a vertex drawn with ``random_state``); the rows are completed and the
    error of the group is ``sqrt(sum_rows sum_v mass_v (x_v - x_hat_v)^2 /
    area)`` over the patch (for poses, the RMS distance in the units of the
    coordinates). Pass it to :class:`~sklearn.model_selection.GridSearchCV`
    or :class:`~skrpca.RegularizedPCACV` as ``scoring=`` to choose ``mu``
    for completion, with :func:`functools.partial` to set the options.

    Parameters
    ----------
    estimator : RegularizedPCA or Pipeline ending in one
        Fitted; or a fitted search over one (:class:`~skrpca.RegularizedPCACV`,
        ``GridSearchCV``), scored as the model it chose.
    X : array-like of shape (n_samples, n_features)
        Held-out functions, complete.
    y : None
        Ignored.
    rows_per_shape : int, default=1
        Rows that share one patch; must divide ``n_samples``.
    fraction : float, default=0.15
        Fraction of the vertices hidden per group, in ``(0, 1)``.
    random_state : int, default=0
        Seeds the patches.
    covariance : {"exact", "truncated"}, default="exact"
        The Gaussian of :meth:`RegularizedPCA.complete`.

    Returns
    -------
    score : float
        ``-mean(error)``; 0 is a perfect fill.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import RegularizedPCA, completion_score
    >>> t = np.linspace(0, 1, 60)
    >>> X = np.array([np.sin(2 * np.pi * (t - s)) for s in np.linspace(0, 1, 9)])
    >>> model = RegularizedPCA(4, mu=0.01, center=False).fit(X[::2])
    >>> bool(-0.05 < completion_score(model, X[1::2]) < 0)
    True
    """
    model, X = _final_step(estimator, X)
    rows_per_shape = check_int(rows_per_shape, "rows_per_shape", minimum=1)
    if not isinstance(fraction, Real) or not 0 < fraction < 1:
        raise ValueError(f"fraction must be a number in (0, 1), got {fraction!r}.")
    X = _complete_rows(model, X, " (the score hides its patches itself)")
    if X.shape[0] % rows_per_shape:
        raise ValueError(
            f"rows_per_shape={rows_per_shape} must divide the {X.shape[0]} rows of X.")
    n_groups = X.shape[0] // rows_per_shape
    mask = completion_mask(model.laplacian_, n_groups, fraction=fraction,
                           random_state=random_state)
    hidden = np.repeat(mask, rows_per_shape, axis=0)
    partial = np.where(hidden, np.nan, X)
    if hasattr(model, "feature_names_in_"):
        # Named as the model's columns, as its input was (no warning of missing names).
        import pandas as pd

        partial = pd.DataFrame(partial, columns=model.feature_names_in_)
    completed = model.complete(partial, covariance=covariance)
    mass = model.laplacian_.mass
    squared = ((completed - X) ** 2 * mass).reshape(n_groups, rows_per_shape, -1).sum(axis=1)
    area = mask @ mass
    errors = np.sqrt((squared * mask).sum(axis=1) / area)
    return float(-errors.mean())
