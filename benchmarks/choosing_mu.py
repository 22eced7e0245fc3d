"""The error of new samples against mu, on pose sets and on noisy fields.

For choosing a default ``mu`` and a rule that holds with few samples. Prints,
for each data set, the error of the held-out samples at each ``mu`` of a
grid, relative to the best ``mu`` of the grid, and which ``mu`` three selection
rules pick from the training samples alone:

- the TOSCA and Sumner horses and the synthetic articulated shape
  (``make_articulated``): train on 2 poses, 100 components,
  ``center=False``; the error is the demo's (area-weighted RMS distance of
  each test pose to its projection, relative to its bounding-box diagonal);
- noisy smooth fields on a bumpy sphere (2,562 vertices): 6 training
  samples, random combinations of the first 40 Laplace-Beltrami
  eigenfunctions with decaying weights plus 20% white noise, 50 components,
  ``center=True``; the error is the RMS error of the projection of 30 new
  noisy samples against their noise-free fields, relative to the fields'
  RMS.

The rules: ``RegularizedPCACV`` with leave-one-pose-out (or 3-fold for the
fields) and the best mean held-out log-likelihood, the best mean held-out
reconstruction error (``generalization_score``), and ``mu_between_scores``
of the two.

With ``--few-poses``, it measures instead how the choice by
cross-validation compares with the default ``mu = 0.01`` over many sets of
training poses of the shipped horses: every pair of the TOSCA horse's 8
poses, 28 seeded pairs of the Sumner horse's 35, and 10 seeded sets of 4
(both horses) and of 8 (Sumner). For each set, 100 components,
``center=False`` and ``mu`` in {1e-3, 1e-2, ..., 1e3}: the error of the
other poses (``-generalization_score``; of 8 of them drawn with a seed on
the Sumner horse) at each ``mu``, and the ``mu`` that
``RegularizedPCACV`` over the training poses alone (leave-one-pose-out)
picks by its default score and by ``generalization_score``, each with the
best mean score, the one-standard-error rule and the default unless beaten
by a standard error, and by ``mu_between_scores`` of the two (the ``mu`` of
the grid nearest to the default between their choices). It prints, per rule,
the mean and the largest ratio of the error at its pick to the error at the
default, and to the error at the best ``mu`` of the grid.

Usage::

    python benchmarks/choosing_mu.py
    python benchmarks/choosing_mu.py --few-poses
    python benchmarks/choosing_mu.py --few-poses --cases 1 3   # some of the five cases
"""

import argparse
import itertools

import numpy as np
from sklearn.model_selection import KFold, LeaveOneGroupOut

from skrpca import (
    RegularizedPCA,
    RegularizedPCACV,
    cotangent_laplacian,
    generalization_score,
    log_likelihood_score,
    mu_between_scores,
    pose_groups,
    poses_to_samples,
    relative_rms_error,
    samples_to_poses,
)
from skrpca.datasets import load_sumner_horse, load_tosca_horse, make_articulated, make_icosphere

MUS = (0.0, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)


def pose_set(data, n_components=100):
    vertices, faces = data.vertices, data.faces
    laplacian = cotangent_laplacian((vertices[0], faces))
    train, test = vertices[:2], vertices[2:]
    X_train, X_test = poses_to_samples(train), poses_to_samples(test)
    errors = []
    for mu in MUS:
        model = RegularizedPCA(n_components, mu=mu, laplacian=laplacian, center=False,
                               random_state=0).fit(X_train)
        approx = samples_to_poses(model.inverse_transform(model.transform(X_test)))
        errors.append(np.mean(relative_rms_error(test, approx, laplacian.mass)))
    search = RegularizedPCACV((n_components,), MUS, laplacian=laplacian, center=False,
                              cv=LeaveOneGroupOut(), scoring=FEW_SCORING,
                              refit=mu_between_scores, random_state=0)
    return np.array(errors), _picks(search.fit(X_train, groups=pose_groups(2)))


def noisy_fields(n_components=50, seed=0):
    V, F = make_icosphere(4, bumps=0.15, random_state=0)
    laplacian = cotangent_laplacian((V, F))
    _, modes = laplacian.eigenbasis(41)
    rng = np.random.default_rng(seed)
    weights = 1.0 / np.arange(1, 41)

    def draw(n):
        fields = (rng.normal(size=(n, 40)) * weights) @ modes[:, 1:].T
        noise = 0.2 * np.sqrt(np.mean(fields**2)) * rng.normal(size=fields.shape)
        return fields, fields + noise

    _, X_train = draw(6)
    truth, X_test = draw(30)
    errors = []
    for mu in MUS:
        model = RegularizedPCA(n_components, mu=mu, laplacian=laplacian,
                               random_state=0).fit(X_train)
        approx = model.inverse_transform(model.transform(X_test))
        errors.append(np.sqrt(np.mean((approx - truth) ** 2) / np.mean(truth**2)))
    search = RegularizedPCACV((n_components,), MUS, laplacian=laplacian, cv=KFold(3),
                              scoring=FEW_SCORING, refit=mu_between_scores, random_state=0)
    return np.array(errors), _picks(search.fit(X_train))


def _picks(search):
    """The ``mu`` of the best mean likelihood, of the best mean reconstruction error,
    and of :func:`mu_between_scores` (the refit's)."""
    results = search.cv_results_
    return [results["param_mu"][int(np.argmin(results[f"rank_test_{name}"]))]
            for name in FEW_SCORING] + [search.mu_]


FEW_MUS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3)
FEW_SCORING = {"likelihood": log_likelihood_score, "reconstruction": generalization_score}
DEFAULT = FEW_MUS.index(1e-2)


def _rows(poses):
    return np.concatenate([np.arange(3 * p, 3 * p + 3) for p in poses])


def _pose_sets(n_poses, size, count, seed):
    """Every set of ``size`` poses if there are at most ``count``, else ``count``
    distinct sets drawn with ``seed``."""
    every = list(itertools.combinations(range(n_poses), size))
    if len(every) <= count:
        return every
    rng = np.random.default_rng(seed)
    return [every[i] for i in sorted(rng.choice(len(every), count, replace=False))]


def _rank(mean):
    """1 for the best mean score, as ``rank_test_<name>`` of ``cv_results_``."""
    return np.argsort(np.argsort(-mean, kind="stable")) + 1


def one_se(scores):
    """Index of the largest ``mu`` whose mean score is within one standard error (over
    the folds, of the best candidate) of the best; ``scores`` is (folds, mus)."""
    mean = scores.mean(axis=0)
    best = int(np.argmax(mean))
    error = scores[:, best].std(ddof=1) / np.sqrt(scores.shape[0])
    return int(np.flatnonzero(mean >= mean[best] - error)[-1])


def _search(X, laplacian, splits):
    return RegularizedPCACV((100,), FEW_MUS, laplacian=laplacian, center=False, cv=splits,
                            scoring=FEW_SCORING,
                            refit=False, random_state=0).fit(X).cv_results_


def default_unless_beaten(scores, reference=DEFAULT):
    """Index of the best mean score if it beats ``reference`` by more than the standard
    error of their difference over the folds, else ``reference``."""
    mean = scores.mean(axis=0)
    best = int(np.argmax(mean))
    difference = scores[:, best] - scores[:, reference]
    error = difference.std(ddof=1) / np.sqrt(scores.shape[0])
    return best if difference.mean() > error else reference


def few_pose_table(data, size, count, seed=0, max_test=8):
    """Per rule, the ratios of the error at its pick to the default's and the best's.

    The test poses of a set are the other poses, ``max_test`` of them drawn with
    ``seed`` where there are more.
    """
    n_poses = data.vertices.shape[0]
    laplacian = cotangent_laplacian((data.vertices[0], data.faces))
    rng = np.random.default_rng(seed + 1)
    ratios = {}
    tables = []
    for chosen in _pose_sets(n_poses, size, count, seed):
        others = [p for p in range(n_poses) if p not in chosen]
        if len(others) > max_test:
            others = sorted(rng.choice(others, max_test, replace=False).tolist())
        # Training on the set and testing on the others, then its leave-one-pose-out
        # folds, on the rows of these poses alone.
        used = list(chosen) + others
        local = {p: i for i, p in enumerate(used)}
        splits = [(_rows([local[p] for p in chosen]), _rows([local[p] for p in others]))]
        splits += [(_rows([local[q] for q in chosen if q != p]), _rows([local[p]]))
                   for p in chosen]
        tables.append((used, splits))
    # Sets on the same poses share one search (and one Krylov basis).
    searches = {}
    for used, splits in tables:
        searches.setdefault(tuple(sorted(used)), []).append((used, splits))
    results = []
    for key, members in searches.items():
        X = poses_to_samples(data.vertices[list(key)])
        position = {p: i for i, p in enumerate(key)}
        remapped = []
        for used, splits in members:
            back = np.concatenate([np.arange(3 * position[p], 3 * position[p] + 3)
                                   for p in used])
            remapped.append([(back[train], back[test]) for train, test in splits])
        cv_results = _search(X, laplacian, [split for member in remapped for split in member])
        first = 0
        for member in remapped:
            results.append((cv_results, first))
            first += len(member)
    for cv_results, first in results:
        error = -cv_results[f"split{first}_test_reconstruction"]
        folds = range(first + 1, first + 1 + size)
        picks = {"default mu = 0.01": DEFAULT, "best mu of the grid": int(np.argmin(error))}
        folds_only = {"param_mu": cv_results["param_mu"]}
        for key, name in (("likelihood", "likelihood"), ("reconstruction", "generalization_score")):
            scores = np.array([cv_results[f"split{k}_test_{key}"] for k in folds])
            picks[f"CV, {name}, best"] = int(np.argmax(scores.mean(axis=0)))
            picks[f"CV, {name}, one-SE"] = one_se(scores)
            picks[f"CV, {name}, default unless beaten"] = default_unless_beaten(scores)
            folds_only[f"rank_test_{key}"] = _rank(scores.mean(axis=0))
        picks["CV, mu_between_scores"] = mu_between_scores(folds_only)
        for rule, pick in picks.items():
            ratios.setdefault(rule, []).append(
                (error[pick] / error[DEFAULT], error[pick] / error.min(), FEW_MUS[pick]))
    return len(results), {rule: np.array(value) for rule, value in ratios.items()}


FEW_POSE_CASES = [("TOSCA horse", load_tosca_horse, 2, 28),
                  ("Sumner horse", load_sumner_horse, 2, 28),
                  ("TOSCA horse", load_tosca_horse, 4, 10),
                  ("Sumner horse", load_sumner_horse, 4, 10),
                  ("Sumner horse", load_sumner_horse, 8, 10)]


def few_poses(cases, save=None):
    cases = [FEW_POSE_CASES[i] for i in cases]
    print("error of the other poses at each rule's mu, over sets of training poses")
    print(f"{'data':<13} | {'poses':>5} | {'sets':>4} | {'rule':<44} | {'/ default':>9} | "
          f"{'max':>6} | {'> 1%':>4} | {'/ best':>6} | {'max':>6} | mu picked (count)")
    for name, load, size, count in cases:
        n_sets, ratios = few_pose_table(load(), size, count)
        if save:
            np.savez(f"{save}-{name.split()[0]}-{size}.npz", **ratios)
        for rule, value in ratios.items():
            mus, counts = np.unique(value[:, 2], return_counts=True)
            print(f"{name:<13} | {size:>5} | {n_sets:>4} | {rule:<44} | "
                  f"{value[:, 0].mean():9.4f} | {value[:, 0].max():6.4f} | "
                  f"{np.sum(value[:, 0] > 1.01):>4} | {value[:, 1].mean():6.4f} | "
                  f"{value[:, 1].max():6.4f} | "
                  + " ".join(f"{m:g} ({c})" for m, c in zip(mus, counts)), flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--few-poses", action="store_true",
                        help="compare the choice by cross-validation with the default")
    parser.add_argument("--cases", type=int, nargs="*", default=range(len(FEW_POSE_CASES)),
                        help="with --few-poses, which cases (0 to 4) to run")
    parser.add_argument("--save", help="with --few-poses, save each case's ratios to "
                                       "SAVE-<data>-<poses>.npz")
    args = parser.parse_args()
    if args.few_poses:
        few_poses(args.cases, args.save)
        return
    sets = {"TOSCA horse": lambda: pose_set(load_tosca_horse()),
            "Sumner horse": lambda: pose_set(load_sumner_horse()),
            "synthetic shape": lambda: pose_set(make_articulated(n_poses=8, random_state=0)),
            "noisy fields": noisy_fields}
    print("error of new samples / error at the best mu of the grid")
    print(f"{'data':<16} | " + " | ".join(f"{mu:>7g}" for mu in MUS)
          + " | best error | CV pick (likelihood) | CV pick (reconstruction) | between")
    for name, run in sets.items():
        errors, picks = run()
        best = errors.min()
        print(f"{name:<16} | " + " | ".join(f"{e / best:7.3f}" for e in errors)
              + f" | {100 * best:9.3f}% | {picks[0]:>20g} | {picks[1]:>24g} | "
              f"{picks[2]:>7g}", flush=True)


if __name__ == "__main__":
    main()
