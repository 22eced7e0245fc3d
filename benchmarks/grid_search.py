"""Grid search over mu and n_components on the TOSCA horse, against one fit.

The set-up of the paper's experiment as a model-selection problem: the 8
poses of the TOSCA horse (19,248 vertices) as 24 coordinate functions
(``center=False``), a 5 x 5 grid over ``mu`` in {1e-3, 1e-2, 0.1, 1, 10} and
``n_components`` in {20, 40, 60, 80, 100}, ``GroupKFold(4)`` by pose: 100
fits plus the refit. Prints the wall time of:

- one ``RegularizedPCA(n_components=100)`` fit on a new Laplacian (the
  unit of the table);
- the grid search on a new Laplacian (everything that depends only on the
  operator, and the nested solutions, cached on it and shared by the
  clones);
- the same grid search with caching disabled (a Laplacian that keeps
  nothing), as every fit would run without a shared operator.

Usage::

    python benchmarks/grid_search.py
    python benchmarks/grid_search.py --skip-uncached     # the cached run only
"""

import argparse
import time

import numpy as np
from sklearn.model_selection import GridSearchCV, GroupKFold

from skrpca import Laplacian, RegularizedPCA, cotangent_laplacian, pose_groups, poses_to_samples
from skrpca.datasets import load_tosca_horse

GRID = {"mu": [1e-3, 1e-2, 1e-1, 1.0, 10.0], "n_components": [20, 40, 60, 80, 100]}


class UncachedLaplacian(Laplacian):
    """A Laplacian that keeps nothing between uses: every fit starts from scratch."""

    @property
    def _cache(self):
        return {}

    @_cache.setter
    def _cache(self, value):
        pass


def timed(function):
    start = time.perf_counter()
    result = function()
    return time.perf_counter() - start, result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-uncached", action="store_true")
    parser.add_argument("--n-jobs", type=int, default=None)
    args = parser.parse_args()

    horse = load_tosca_horse()
    X = poses_to_samples(horse.vertices)
    groups = pose_groups(len(horse.vertices))
    operator = cotangent_laplacian((horse.vertices[0], horse.faces))

    def fresh(kind=Laplacian):
        return kind(operator.stiffness, operator.mass)

    one, _ = timed(lambda: RegularizedPCA(100, laplacian=fresh(), center=False,
                                          random_state=0).fit(X))
    print(f"TOSCA horse: {X.shape[0]} rows x {X.shape[1]} vertices; "
          f"grid {len(GRID['mu'])} x {len(GRID['n_components'])}, GroupKFold(4) by pose")
    print(f"{'run':<34} | {'seconds':>8} | {'x one fit':>9}")
    print("-" * 58)
    print(f"{'one fit, 100 components':<34} | {one:8.2f} | {1.0:9.2f}")

    def search(laplacian):
        grid = GridSearchCV(RegularizedPCA(laplacian=laplacian, center=False, random_state=0),
                            GRID, cv=GroupKFold(4), n_jobs=args.n_jobs)
        return grid.fit(X, groups=groups)

    cached, result = timed(lambda: search(fresh()))
    n_fits = len(result.cv_results_["params"]) * 4 + 1
    print(f"{f'grid search, cached ({n_fits} fits)':<34} | {cached:8.2f} | {cached / one:9.2f}",
          flush=True)
    if not args.skip_uncached:
        uncached, other = timed(lambda: search(fresh(UncachedLaplacian)))
        print(f"{'grid search, caching disabled':<34} | {uncached:8.2f} | {uncached / one:9.2f}")
        np.testing.assert_allclose(other.cv_results_["mean_test_score"],
                                   result.cv_results_["mean_test_score"], rtol=1e-6)
    print(f"best: {result.best_params_}")


if __name__ == "__main__":
    main()
