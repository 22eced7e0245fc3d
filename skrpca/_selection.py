"""A rule to choose ``mu`` from two cross-validated scores, for ``refit=``."""

import numpy as np

__all__ = ["mu_between_scores"]


def mu_between_scores(cv_results, *, scores=("likelihood", "reconstruction"), mu=0.01,
                      param="mu"):
    """The candidate whose ``mu`` is nearest to ``mu`` between two scores' choices.

    A ``refit`` callable for :class:`~skrpca.RegularizedPCACV` (or
    ``GridSearchCV``) with two metrics. Each metric chooses its best ``mu``;
    the rule takes the ``mu`` of the grid between the two that is nearest to
    ``mu`` (on a log scale): ``mu`` itself where the two choices lie on
    either side of it, otherwise the nearer choice. Among the candidates with
    that ``mu``, it takes the best of the first metric (its
    ``n_components``).

    With few poses, the held-out log-likelihood and the held-out
    reconstruction error err in opposite directions: the likelihood prefers
    less smoothing than the reconstruction of new poses wants, and the
    reconstruction error, whose folds train on a pose fewer, prefers more.
    Where both move away from the default ``mu`` in the same direction the
    data say so; where they disagree the default stays. See
    :doc:`/choosing` for the measurements.

    Parameters
    ----------
    cv_results : dict
        ``cv_results_`` of a search over ``mu`` (and ``n_components``),
        with ``param_<param>`` and ``rank_test_<name>`` for both ``scores``.
    scores : tuple of two str, default=("likelihood", "reconstruction")
        The names of the two metrics in the search's ``scoring`` dict.
    mu : float, default=0.01
        The value to stay nearest to (``RegularizedPCA``'s default), > 0.
    param : str, default="mu"
        The parameter's name in ``cv_results`` (``param_<param>``): for a
        ``GridSearchCV`` over a pipeline, for example
        ``"regularizedpca__mu"``.

    Returns
    -------
    index : int
        The chosen candidate's index in ``cv_results``.

    Examples
    --------
    >>> import numpy as np
    >>> from skrpca import mu_between_scores
    >>> cv_results = {"param_mu": np.array([1e-3, 1e-2, 1e-1]),
    ...               "rank_test_likelihood": np.array([1, 2, 3]),
    ...               "rank_test_reconstruction": np.array([3, 2, 1])}
    >>> mu_between_scores(cv_results)  # they disagree: the default
    1
    >>> cv_results["rank_test_reconstruction"] = np.array([2, 1, 3])
    >>> mu_between_scores(cv_results)  # both at or below 0.01
    1
    >>> cv_results["rank_test_reconstruction"] = np.array([1, 2, 3])
    >>> mu_between_scores(cv_results)  # both below 0.01
    0
    """
    if (isinstance(scores, str) or len(scores) != 2
            or not all(isinstance(name, str) for name in scores)):
        raise TypeError(f"scores must be the names of two metrics, got {scores!r}.")
    try:
        mu = float(mu)
    except (TypeError, ValueError):
        raise TypeError(f"mu must be a number, got {mu!r}.") from None
    if not (np.isfinite(mu) and mu > 0):
        raise ValueError(f"mu must be finite and > 0, got {mu}.")
    key = f"param_{param}"
    missing = [name for name in [key] + [f"rank_test_{name}" for name in scores]
               if name not in cv_results]
    if missing:
        metrics = sorted(name[len("rank_test_"):] for name in cv_results
                         if name.startswith("rank_test_"))
        params = sorted(name[len("param_"):] for name in cv_results
                        if name.startswith("param_"))
        raise ValueError(
            f"cv_results has no {', '.join(missing)}: mu_between_scores needs a search over "
            f"{param} scored by two metrics named {list(scores)}; its metrics are {metrics} "
            f"and its parameters {params}. Pass scores=(first, second) and param=name to "
            "name them.")
    # Candidates with no value of the parameter (a list of grids, one without it) are
    # masked in cv_results: they take no part.
    column = np.ma.asarray(cv_results[key])
    searched = ~np.ma.getmaskarray(column)
    if not searched.any():
        raise ValueError(f"no candidate of cv_results has a value of {param!r}.")
    mus = np.where(searched, np.ma.filled(column.astype(float), np.nan), np.nan)
    ranks = [np.where(searched, np.asarray(cv_results[f"rank_test_{name}"], dtype=float),
                      np.inf) for name in scores]
    first, second = (mus[int(np.argmin(rank))] for rank in ranks)
    low, high = min(first, second), max(first, second)
    inside = np.unique(mus[(mus >= low) & (mus <= high)])
    target = min(max(mu, low), high)
    if target == 0:
        chosen = 0.0
    else:
        # mu = 0 is farther from any positive target than every positive mu.
        distance = np.full(inside.shape, np.inf)
        positive = inside > 0
        distance[positive] = np.abs(np.log(inside[positive]) - np.log(target))
        chosen = inside[int(np.argmin(distance))] if positive.any() else 0.0
    candidates = np.flatnonzero(mus == chosen)
    return int(candidates[np.argmin(ranks[0][candidates])])
