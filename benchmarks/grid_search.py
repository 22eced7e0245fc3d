"""Model selection over mu and n_components on the TOSCA horse, against one fit.

The set-up of the paper's experiment as a model-selection problem: the 8
poses of the TOSCA horse (19,248 vertices) as 24 coordinate functions
(``center=False``), a 5 x 5 grid over ``mu`` in {1e-3, 1e-2, 0.1, 1, 10} and
``n_components`` in {20, 40, 60, 80, 100}, ``GroupKFold(4)`` by pose. Prints
the wall time of:

- one ``RegularizedPCA(n_components=100)`` fit on a new Laplacian (the unit
  of the table: it includes the factorization and ``lambda_1``);
- ``RegularizedPCACV`` over the grid, on a new Laplacian: one factorization,
  one Krylov basis for every fold and ``mu``, each problem solved once for
  the largest ``n_components``, and the refit; with the default scoring, with
  ``scoring=generalization_score``, and with both in a dict and
  ``refit=mu_between_scores`` (whose scores it checks equal to the two
  searches'), side by side;
- ``GridSearchCV(RegularizedPCA(...))`` over the same grid on a new
  Laplacian: 100 independent fits and the refit, sharing only the
  operator's factorization (skipped with ``--skip-gridsearch``);

(with ``--jobs-vs-one``, only ``GridSearchCV`` with the default score, in one
process and with ``n_jobs=2``, alternated ``--repeat`` times), and checks that
both give the same ``mean_test_score`` (1e-6 relative) and
the same choice, for both scorings. With ``--repeat N`` the one fit and the
three searches run in N rounds, each printed, and the median over the rounds
of each search's ratio to the one fit of its round closes the table (on a
shared machine one round's ratio moves by up to a third).

Usage::

    python benchmarks/grid_search.py
    python benchmarks/grid_search.py --skip-gridsearch   # RegularizedPCACV only
    python benchmarks/grid_search.py --n-jobs 2          # GridSearchCV on two processes
    python benchmarks/grid_search.py --skip-gridsearch --repeat 5   # and the median ratios
    python benchmarks/grid_search.py --jobs-vs-one --repeat 2       # GridSearchCV on 1 and 2
"""

import argparse
import time

import numpy as np
from sklearn.model_selection import GridSearchCV, GroupKFold

from skrpca import (
    Laplacian,
    RegularizedPCA,
    RegularizedPCACV,
    cotangent_laplacian,
    generalization_score,
    log_likelihood_score,
    mu_between_scores,
    pose_groups,
    poses_to_samples,
)
from skrpca.datasets import load_tosca_horse

MUS = [1e-3, 1e-2, 1e-1, 1.0, 10.0]
N_COMPONENTS = [20, 40, 60, 80, 100]
BOTH = {"likelihood": log_likelihood_score, "reconstruction": generalization_score}


def timed(function):
    start = time.perf_counter()
    result = function()
    return time.perf_counter() - start, result


def tosca_problem():
    """The TOSCA horse's rows, their pose groups, and a maker of new Laplacians.

    Each call of the maker gives a new :class:`Laplacian` of the same
    operator, with nothing computed yet (no factorization, no ``lambda_1``).
    """
    horse = load_tosca_horse()
    X = poses_to_samples(horse.vertices)
    groups = pose_groups(len(horse.vertices))
    operator = cotangent_laplacian((horse.vertices[0], horse.faces))

    def fresh():
        return Laplacian(operator.stiffness, operator.mass)

    return X, groups, fresh


def jobs_vs_one(X, groups, fresh, repeat):
    """GridSearchCV in one process and on two, alternated (a new Laplacian each)."""
    print(f"{'run':<40} | {'seconds':>8} | {'x one process':>13}")
    for _ in range(repeat):
        seconds = {}
        for n_jobs in (None, 2):
            seconds[n_jobs], _ = timed(lambda: GridSearchCV(
                RegularizedPCA(laplacian=fresh(), center=False, random_state=0),
                {"mu": MUS, "n_components": N_COMPONENTS}, cv=GroupKFold(4),
                n_jobs=n_jobs).fit(X, groups=groups))
        print(f"{'GridSearchCV, one process':<40} | {seconds[None]:8.1f} | {1.0:13.2f}")
        print(f"{'GridSearchCV, n_jobs=2':<40} | {seconds[2]:8.1f} | "
              f"{seconds[2] / seconds[None]:13.2f}", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-gridsearch", action="store_true")
    parser.add_argument("--n-jobs", type=int, default=None)
    parser.add_argument("--repeat", type=int, default=1,
                        help="repeat the one fit and RegularizedPCACV, report each")
    parser.add_argument("--jobs-vs-one", action="store_true",
                        help="only GridSearchCV (default score), one process and n_jobs=2 "
                             "alternated --repeat times")
    args = parser.parse_args()

    X, groups, fresh = tosca_problem()
    if args.jobs_vs_one:
        return jobs_vs_one(X, groups, fresh, args.repeat)

    print(f"TOSCA horse: {X.shape[0]} rows x {X.shape[1]} vertices; "
          f"grid {len(MUS)} x {len(N_COMPONENTS)}, GroupKFold(4) by pose")
    print(f"{'run':<40} | {'seconds':>8} | {'x one fit':>9}")
    print("-" * 63)
    ratios = {"default score": [], "generalization_score": [], "both": []}
    for _ in range(args.repeat):
        one, _ = timed(lambda: RegularizedPCA(100, laplacian=fresh(), center=False,
                                              random_state=0).fit(X))
        print(f"{'one fit, 100 components (new Laplacian)':<40} | {one:8.2f} | {1.0:9.2f}")
        fast, search = timed(lambda: RegularizedPCACV(
            N_COMPONENTS, MUS, laplacian=fresh(), center=False, cv=GroupKFold(4),
            random_state=0).fit(X, groups=groups))
        print(f"{'RegularizedPCACV (' + search.solver_ + ')':<40} | {fast:8.2f} | "
              f"{fast / one:9.2f}", flush=True)
        gen, search_gen = timed(lambda: RegularizedPCACV(
            N_COMPONENTS, MUS, laplacian=fresh(), center=False, cv=GroupKFold(4),
            scoring=generalization_score, random_state=0).fit(X, groups=groups))
        print(f"{'  scoring=generalization_score':<40} | {gen:8.2f} | {gen / one:9.2f}",
              flush=True)
        both, search_both = timed(lambda: RegularizedPCACV(
            N_COMPONENTS, MUS, laplacian=fresh(), center=False, cv=GroupKFold(4),
            scoring=BOTH, refit=mu_between_scores, random_state=0).fit(X, groups=groups))
        print(f"{'  both, refit=mu_between_scores':<40} | {both:8.2f} | {both / one:9.2f}",
              flush=True)
        for key, seconds in zip(ratios, (fast, gen, both)):
            ratios[key].append(seconds / one)
        for name, alone in (("likelihood", search), ("reconstruction", search_gen)):
            assert np.array_equal(search_both.cv_results_[f"mean_test_{name}"],
                                  alone.cv_results_["mean_test_score"])
    if args.repeat > 1:
        print(f"median over the {args.repeat} rounds, x one fit of the same round: " + ", ".join(
            f"{key} {np.median(values):.2f}" for key, values in ratios.items()))
    print(f"RegularizedPCACV choice: {search.best_params_}; with both scores and "
          f"mu_between_scores: {search_both.best_params_}")
    if not args.skip_gridsearch:
        jobs = f", n_jobs={args.n_jobs}" if args.n_jobs else ""
        slow, grid = timed(lambda: GridSearchCV(
            RegularizedPCA(laplacian=fresh(), center=False, random_state=0),
            {"mu": MUS, "n_components": N_COMPONENTS}, cv=GroupKFold(4),
            n_jobs=args.n_jobs).fit(X, groups=groups))
        print(f"{'GridSearchCV, 101 fits' + jobs:<40} | {slow:8.2f} | {slow / one:9.2f}")
        mismatch = np.max(np.abs(search.cv_results_["mean_test_score"]
                                 / grid.cv_results_["mean_test_score"] - 1))
        print(f"GridSearchCV choice: {grid.best_params_}; largest relative difference "
              f"of mean_test_score: {mismatch:.1e}")
        assert mismatch < 1e-6 and grid.best_index_ == search.best_index_
        slow_gen, grid_gen = timed(lambda: GridSearchCV(
            RegularizedPCA(laplacian=fresh(), center=False, random_state=0),
            {"mu": MUS, "n_components": N_COMPONENTS}, cv=GroupKFold(4),
            scoring=generalization_score, n_jobs=args.n_jobs).fit(X, groups=groups))
        print(f"{'  scoring=generalization_score' + jobs:<40} | {slow_gen:8.2f} | "
              f"{slow_gen / one:9.2f}")
        mismatch = np.max(np.abs(search_gen.cv_results_["mean_test_score"]
                                 / grid_gen.cv_results_["mean_test_score"] - 1))
        print(f"GridSearchCV choice (generalization_score): {grid_gen.best_params_}; largest "
              f"relative difference of mean_test_score: {mismatch:.1e}")
        assert mismatch < 1e-6 and grid_gen.best_index_ == search_gen.best_index_


if __name__ == "__main__":
    main()
