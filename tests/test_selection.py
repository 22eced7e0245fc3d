"""mu_between_scores against choices worked out by hand."""

import numpy as np
import pytest

from skrpca import mu_between_scores


def results(mus, first, second, n_components=None):
    """cv_results_ with the given mean scores (higher is better) of the two metrics."""
    out = {"param_mu": np.ma.MaskedArray(mus, mask=False, dtype=object)}
    if n_components is not None:
        out["param_n_components"] = np.array(n_components)
    for name, scores in (("likelihood", first), ("reconstruction", second)):
        scores = np.asarray(scores, dtype=float)
        out[f"mean_test_{name}"] = scores
        out[f"rank_test_{name}"] = np.argsort(np.argsort(-scores, kind="stable")) + 1
    return out


MUS = [1e-3, 1e-2, 1e-1, 1.0]


@pytest.mark.parametrize("first, second, expected", [
    ([4, 3, 2, 1], [1, 2, 3, 4], 1),   # 1e-3 and 1: on either side of 0.01, which stays
    ([4, 3, 2, 1], [3, 4, 2, 1], 1),   # 1e-3 and 0.01: 0.01 is between
    ([4, 3, 2, 1], [4, 3, 2, 1], 0),   # both 1e-3: below 0.01, so 1e-3
    ([1, 2, 3, 4], [1, 2, 4, 3], 2),   # 1 and 0.1: both above, the nearer is 0.1
    ([1, 2, 4, 3], [1, 2, 3, 4], 2),   # the same, the other way round
])
def test_the_grid_mu_nearest_the_default_between_the_two_choices(first, second, expected):
    assert mu_between_scores(results(MUS, first, second)) == expected


def test_a_default_off_the_grid_takes_the_nearest_on_a_log_scale():
    mus = [1e-4, 3e-3, 1e-1]
    # Both choices bracket 0.01, which is not on the grid: log10 distances 0.52 and 1.
    assert mu_between_scores(results(mus, [3, 2, 1], [1, 2, 3])) == 1
    assert mu_between_scores(results(mus, [3, 2, 1], [1, 2, 3]), mu=0.05) == 2


def test_mu_zero_is_farther_than_every_positive_mu():
    mus = [0.0, 1e-3, 1.0]
    assert mu_between_scores(results(mus, [3, 2, 1], [1, 2, 3])) == 1  # 0 to 1: 1e-3
    assert mu_between_scores(results(mus, [3, 2, 1], [1, 3, 2])) == 1  # 0 to 1e-3: 1e-3
    assert mu_between_scores(results(mus, [3, 2, 1], [3, 2, 1])) == 0  # both 0


def test_the_first_metric_chooses_n_components_at_the_chosen_mu():
    mus = [1e-3, 1e-3, 1e-2, 1e-2]
    ns = [10, 20, 10, 20]
    # The likelihood's best is (1e-3, 20), the error's (1e-2, 20): 1e-2 is between, and
    # at 1e-2 the likelihood prefers 10 components.
    cv_results = results(mus, [3, 4, 2, 1], [1, 2, 3, 4], ns)
    assert mu_between_scores(cv_results) == 2
    # Named other metrics, in the other order: the error chooses n_components.
    renamed = {key.replace("likelihood", "b").replace("reconstruction", "a"): value
               for key, value in cv_results.items()}
    assert mu_between_scores(renamed, scores=("a", "b")) == 3


def test_a_search_over_a_pipeline_names_its_parameter():
    cv_results = results(MUS, [4, 3, 2, 1], [4, 3, 2, 1])
    cv_results["param_regularizedpca__mu"] = cv_results.pop("param_mu")
    assert mu_between_scores(cv_results, param="regularizedpca__mu") == 0


def test_bad_arguments_are_refused():
    cv_results = results(MUS, [4, 3, 2, 1], [1, 2, 3, 4])
    with pytest.raises(ValueError, match=r"no rank_test_error.*metrics are \['likelihood', "
                                         r"'reconstruction'\]"):
        mu_between_scores(cv_results, scores=("likelihood", "error"))
    with pytest.raises(ValueError, match=r"no param_pca__mu.*its parameters \['mu'\]"):
        mu_between_scores(cv_results, param="pca__mu")
    for scores in (("likelihood",), "ab", ("likelihood", 2)):
        with pytest.raises(TypeError, match="names of two metrics"):
            mu_between_scores(cv_results, scores=scores)
    with pytest.raises(TypeError, match="mu must be a number, got 'small'"):
        mu_between_scores(cv_results, mu="small")
    for mu in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="mu must be finite and > 0"):
            mu_between_scores(cv_results, mu=mu)


def test_candidates_without_a_value_of_mu_take_no_part():
    # GridSearchCV over a list of grids, one without mu: those candidates are masked
    # in param_mu and are never chosen, whatever their ranks.
    cv_results = results(MUS + [0.0, 0.0], [4, 3, 2, 1, 9, 8], [1, 2, 3, 4, 9, 8])
    cv_results["param_mu"] = np.ma.MaskedArray(MUS + [0.0, 0.0],
                                               mask=[False] * 4 + [True] * 2, dtype=object)
    assert mu_between_scores(cv_results) == 1
    cv_results["param_mu"].mask = True
    with pytest.raises(ValueError, match="no candidate of cv_results has a value of 'mu'"):
        mu_between_scores(cv_results)
