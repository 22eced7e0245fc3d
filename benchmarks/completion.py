"""Completion of partial poses: the exact Gaussian, the truncated model, PCA and the harmonic fill.

Trains on 2 poses of a pose set (``center=False``, 100 components), then
hides, in each other pose, two patches of 15% of the vertices (the nearest
to a random vertex, seeded) one at a time, and completes the pose with
``RegularizedPCA.complete``. The error of a case is the area-weighted RMS
distance on the hidden patch, in % of the pose's bounding-box diagonal; the
table gives the mean over the cases and the median time of one completion
(the three coordinate rows of a pose share one pattern), for:

- PCA: ``mu = 0`` with the 6 components of the training poses, its Gaussian
  (``covariance="truncated"``, probabilistic PCA);
- the truncated model ``P diag(v) P^T + noise (A^-1 - P P^T)`` at each ``mu``
  (``covariance="truncated"``), and its best over ``mu`` in 1e-4 .. 1e-1;
- the exact model ``C + t W^+`` (``covariance="exact"``, the default) at each
  ``mu``, the default ``mu = 0.01`` marked;
- the harmonic fill ``x_m = -W_mm^-1 W_mo x_o`` (SuperLU, no model).

It then prints the ratios the exact model is held to, the time of
``return_std=True`` on one patch, and the time of a completion from 20
landmarks on a bumpy icosphere of 163,842 vertices (level 7), trained on
two other bumpy spheres.

Usage::

    python benchmarks/completion.py                      # both horses, the landmarks
    python benchmarks/completion.py --datasets tosca --seed 1 --no-landmarks
    python benchmarks/completion.py --datasets open     # the TOSCA horse with two holes cut
"""

import argparse
import time

import numpy as np
import scipy.sparse.linalg

from skrpca import (
    RegularizedPCA,
    cotangent_laplacian,
    patch_around,
    poses_to_samples,
    samples_to_poses,
)
from skrpca.datasets import load_sumner_horse, load_tosca_horse, make_icosphere

MUS = (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 1e3)
TRUNCATED_GRID = (1e-4, 1e-3, 1e-2, 1e-1)
DEFAULT_MU = 1e-2


def cut_holes(vertices, faces, n_holes, fraction, seed):
    """The pose set with ``n_holes`` patches of vertices removed: an open surface."""
    rng = np.random.default_rng(seed)
    removed = np.zeros(vertices.shape[1], dtype=bool)
    for center in rng.integers(0, vertices.shape[1], size=n_holes):
        removed |= patch_around(vertices[0], int(center), fraction)
    keep_face = ~removed[faces].any(axis=1)
    faces = faces[keep_face]
    used = np.unique(faces)
    remap = -np.ones(vertices.shape[1], dtype=int)
    remap[used] = np.arange(len(used))
    return vertices[:, used], remap[faces]


def load(name):
    if name == "tosca":
        data = load_tosca_horse()
        return "TOSCA horse", data.vertices, data.faces
    if name == "sumner":
        data = load_sumner_horse()
        return "Sumner horse", data.vertices, data.faces
    data = load_tosca_horse()
    vertices, faces = cut_holes(data.vertices, data.faces, 2, 0.05, seed=0)
    return "TOSCA horse, two holes cut (open)", vertices, faces


def error_percent(completed, pose, mask, mass):
    squared = np.sum((completed[mask] - pose[mask]) ** 2, axis=1)
    rms = np.sqrt(squared @ mass[mask] / mass[mask].sum())
    return 100 * rms / np.linalg.norm(np.ptp(pose, axis=0))


def timed(function):
    tic = time.perf_counter()
    out = function()
    return out, time.perf_counter() - tic


def harmonic_fill(stiffness, partial):
    """``x_m = -W_mm^-1 W_mo x_o`` for each coordinate (the mean is 0 here)."""
    m = np.isnan(partial[:, 0])
    W = stiffness.tocsr()
    lu = scipy.sparse.linalg.splu(W[m][:, m].tocsc())
    filled = partial.copy()
    filled[m] = -lu.solve(np.asarray(W[m][:, ~m] @ partial[~m]))
    return filled


def run_dataset(name, args):
    title, vertices, faces = load(name)
    train = [0, 1]
    test = [p for p in range(len(vertices)) if p not in train]
    laplacian = cotangent_laplacian((vertices[0], faces))
    mass = laplacian.mass
    X_train = poses_to_samples(vertices[train])
    rng = np.random.default_rng(args.seed)
    cases = [(pose, patch_around(vertices[pose], int(center), args.fraction))
             for pose in test for center in rng.integers(0, len(mass), size=args.patches)]

    def partial_of(pose, mask):
        partial = vertices[pose].copy()
        partial[mask] = np.nan
        return partial

    rows = {}

    def record(label, fill):
        errors, seconds = [], []
        for pose, mask in cases:
            partial = partial_of(pose, mask)
            completed, elapsed = timed(lambda: fill(partial))
            errors.append(error_percent(completed, vertices[pose], mask, mass))
            seconds.append(elapsed)
        rows[label] = (float(np.mean(errors)), float(np.median(seconds)))

    def with_model(model, **options):
        def fill(partial):
            X = poses_to_samples(partial[np.newaxis], allow_missing=True)
            return samples_to_poses(model.complete(X, **options))[0]
        return fill

    pca = RegularizedPCA(len(X_train), mu=0.0, laplacian=laplacian, center=False).fit(X_train)
    record("PCA (mu = 0, 6 components)", with_model(pca, covariance="truncated"))
    models = {}
    for mu in MUS:
        models[mu] = RegularizedPCA(args.n_components, mu=mu, laplacian=laplacian,
                                    center=False, random_state=0).fit(X_train)
    for mu in TRUNCATED_GRID + (1e3,):
        record(f"truncated, mu = {mu:g}", with_model(models[mu], covariance="truncated"))
    record("harmonic fill (W alone)", lambda partial: harmonic_fill(laplacian.stiffness,
                                                                    partial))
    for mu in MUS:
        mark = " (default)" if mu == DEFAULT_MU else ""
        record(f"exact, mu = {mu:g}{mark}", with_model(models[mu]))

    best_label = min((f"truncated, mu = {mu:g}" for mu in TRUNCATED_GRID),
                     key=lambda label: rows[label][0])
    best = rows[best_label][0]
    pca_error = rows["PCA (mu = 0, 6 components)"][0]
    print(f"\n{title}: {len(mass)} vertices; train on poses {train}; {len(cases)} cases "
          f"({args.patches} patches of {args.fraction:.0%} in each of {len(test)} poses, "
          f"seed {args.seed}); {args.n_components} components")
    print(f"{'model':<34} | {'error %':>8} | {'x PCA':>6} | {'x best trunc.':>13} | "
          f"{'time / case':>11}")
    print("-" * 86)
    for label, (error, seconds) in rows.items():
        print(f"{label:<34} | {error:8.2f} | {error / pca_error:6.2f} | {error / best:13.2f} | "
              f"{seconds * 1e3:8.1f} ms")
    exact = rows[f"exact, mu = {DEFAULT_MU:g} (default)"][0]
    harmonic = rows["harmonic fill (W alone)"][0]
    at_large = rows["exact, mu = 1000"][0]
    print(f"exact at the default mu: {exact / best:.2f}x the best truncated ({best_label}), "
          f"{exact / pca_error:.2f}x PCA; exact at mu = 1e3: {at_large / harmonic:.3f}x the "
          "harmonic fill")

    pose, mask = cases[0]
    X = poses_to_samples(partial_of(pose, mask)[np.newaxis], allow_missing=True)
    model = models[DEFAULT_MU]
    model.complete(X, return_std=True)
    _, mean_seconds = timed(lambda: model.complete(X))
    _, std_seconds = timed(lambda: model.complete(X, return_std=True))
    _, draw_seconds = timed(lambda: model.sample_completions(X, 10, random_state=0))
    print(f"one {args.fraction:.0%} patch ({mask.sum()} hidden vertices): mean "
          f"{mean_seconds * 1e3:.0f} ms, with return_std {std_seconds * 1e3:.0f} ms, "
          f"10 draws {draw_seconds * 1e3:.0f} ms")


def run_landmarks(args):
    level = args.landmark_level
    shapes = [make_icosphere(level, bumps=0.2, random_state=seed)[0] for seed in range(3)]
    faces = make_icosphere(level)[1]
    laplacian = cotangent_laplacian((shapes[0], faces))
    X_train = np.vstack([shape.T for shape in shapes[:2]])
    model, fit_seconds = timed(lambda: RegularizedPCA(
        2, mu=DEFAULT_MU, laplacian=laplacian, center=False, random_state=0).fit(X_train))
    rng = np.random.default_rng(args.seed)
    observed = rng.choice(laplacian.n_vertices, 20, replace=False)
    X = np.full((3, laplacian.n_vertices), np.nan)
    X[:, observed] = shapes[2].T[:, observed]
    seconds = []
    for _ in range(3):
        completed, elapsed = timed(lambda: model.complete(X))
        seconds.append(elapsed)
    truth = shapes[2]
    error = np.sqrt(np.sum((completed.T - truth) ** 2, axis=1) @ laplacian.mass
                    / laplacian.mass.sum())
    print(f"\n20 landmarks on a bumpy icosphere of {laplacian.n_vertices} vertices: complete "
          f"{np.median(seconds):.2f} s (median of 3; the fit took {fit_seconds:.1f} s); "
          f"RMS error {100 * error / np.linalg.norm(np.ptp(truth, axis=0)):.2f}% of the "
          "diagonal")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=["tosca", "sumner"],
                        choices=["tosca", "sumner", "open"])
    parser.add_argument("--n-components", type=int, default=100)
    parser.add_argument("--patches", type=int, default=2)
    parser.add_argument("--fraction", type=float, default=0.15)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--landmark-level", type=int, default=7)
    parser.add_argument("--no-landmarks", action="store_true")
    args = parser.parse_args()
    for name in args.datasets:
        run_dataset(name, args)
    if not args.no_landmarks:
        run_landmarks(args)


if __name__ == "__main__":
    main()
