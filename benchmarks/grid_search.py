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
  clones), with ``n_components`` listed in increasing order, and again in
  decreasing order (the first fit of each problem then computes the
  largest basis, and every smaller one is nested in it);
- the same grid search without sharing: every clone gets its own copy of
  the Laplacian, so each fit validates and factors the operator anew and
  finds no solution of an earlier fit (what a plain pair of matrices would
  cost).

Usage::

    python benchmarks/grid_search.py
    python benchmarks/grid_search.py --skip-unshared     # the shared run only
    python benchmarks/grid_search.py --n-jobs 2          # two worker processes
"""

import argparse
import time

import numpy as np
from sklearn.model_selection import GridSearchCV, GroupKFold

from skrpca import Laplacian, RegularizedPCA, cotangent_laplacian, pose_groups, poses_to_samples
from skrpca.datasets import load_tosca_horse

GRID = {"mu": [1e-3, 1e-2, 1e-1, 1.0, 10.0], "n_components": [20, 40, 60, 80, 100]}


class UnsharedLaplacian(Laplacian):
    """A Laplacian that ``clone`` copies: every fit of a search starts from scratch."""

    def __sklearn_clone__(self):
        return UnsharedLaplacian(self.stiffness, self.mass)


def timed(function):
    start = time.perf_counter()
    result = function()
    return time.perf_counter() - start, result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-unshared", action="store_true")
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
    print("-" * 57)
    print(f"{'one fit, 100 components':<34} | {one:8.2f} | {1.0:9.2f}")

    def search(laplacian, grid=GRID):
        search = GridSearchCV(RegularizedPCA(laplacian=laplacian, center=False, random_state=0),
                              grid, cv=GroupKFold(4), n_jobs=args.n_jobs)
        return search.fit(X, groups=groups)

    cached, result = timed(lambda: search(fresh()))
    n_fits = len(result.cv_results_["params"]) * 4 + 1
    jobs = f", n_jobs={args.n_jobs}" if args.n_jobs else ""
    print(f"{f'grid search, shared ({n_fits} fits{jobs})':<34} | {cached:8.2f} | "
          f"{cached / one:9.2f}", flush=True)
    descending = dict(GRID, n_components=sorted(GRID["n_components"], reverse=True))
    largest_first, _ = timed(lambda: search(fresh(), descending))
    print(f"{'  same, n_components largest first':<34} | {largest_first:8.2f} | "
          f"{largest_first / one:9.2f}", flush=True)
    if not args.skip_unshared:
        unshared, other = timed(lambda: search(fresh(UnsharedLaplacian)))
        print(f"{'grid search, nothing shared' + jobs:<34} | {unshared:8.2f} | "
              f"{unshared / one:9.2f}")
        np.testing.assert_allclose(other.cv_results_["mean_test_score"],
                                   result.cv_results_["mean_test_score"], rtol=1e-6)
    print(f"best: {result.best_params_}")


if __name__ == "__main__":
    main()
