"""Completion of partial poses on the TOSCA horse: PCA, the LBO model and the hybrid.

Trains on 2 poses of the TOSCA horse (``center=False``), then hides, in each
of the 6 other poses, a patch of 15% of the vertices around a random vertex
(3 patches per pose, seeded) and completes the pose with
``RegularizedPCA.complete``: the posterior mean of the hidden vertices under
the model's Gaussian, given the visible ones. Prints the error on the hidden
patch (area-weighted RMS distance, in % of the bounding-box diagonal), mean
over the 18 partial poses, for:

- PCA: ``mu = 0``, the 6 components of the training poses;
- the LBO model: ``mu = 1e4``, where the basis is the LBO eigenbasis;
- the hybrid at each ``mu`` of a small grid, and at the ``mu`` chosen by
  ``RegularizedPCACV`` (leave-one-pose-out on the two training poses, the
  default score: the held-out log-likelihood);

with the ratio to PCA's error.

Usage::

    python benchmarks/completion.py
    python benchmarks/completion.py --n-components 100 --patches 3 --seed 0
"""

import argparse
import time

import numpy as np
from sklearn.model_selection import LeaveOneGroupOut

from skrpca import (
    RegularizedPCA,
    RegularizedPCACV,
    cotangent_laplacian,
    patch_around,
    pose_groups,
    poses_to_samples,
    samples_to_poses,
)
from skrpca.datasets import load_tosca_horse

MUS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)


def patch_error(model, pose, mask, mass):
    """Area-weighted RMS error on the hidden vertices, in % of the bounding-box diagonal."""
    partial = pose.copy()
    partial[mask] = np.nan
    completed = samples_to_poses(model.complete(poses_to_samples(partial[np.newaxis],
                                                                  allow_missing=True)))[0]
    squared = np.sum((completed[mask] - pose[mask]) ** 2, axis=1)
    rms = np.sqrt(squared @ mass[mask] / mass[mask].sum())
    return 100 * rms / np.linalg.norm(np.ptp(pose, axis=0))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-components", type=int, default=100)
    parser.add_argument("--patches", type=int, default=3)
    parser.add_argument("--fraction", type=float, default=0.15)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    horse = load_tosca_horse()
    train, test = [0, 1], list(range(2, len(horse.vertices)))
    laplacian = cotangent_laplacian((horse.vertices[0], horse.faces))
    mass = laplacian.mass
    X_train = poses_to_samples(horse.vertices[train])
    rng = np.random.default_rng(args.seed)
    cases = [(pose, patch_around(horse.vertices[pose], center, args.fraction))
             for pose in test for center in rng.integers(0, len(mass), size=args.patches)]

    tic = time.perf_counter()
    search = RegularizedPCACV((args.n_components,), MUS, laplacian=laplacian, center=False,
                              cv=LeaveOneGroupOut(), random_state=0)
    search.fit(X_train, groups=pose_groups(len(train)))
    cv_seconds = time.perf_counter() - tic

    models = {"PCA (mu = 0, 6 components)": RegularizedPCA(
        len(X_train), mu=0.0, laplacian=laplacian, center=False)}
    models["LBO model (mu = 1e4)"] = RegularizedPCA(
        args.n_components, mu=1e4, laplacian=laplacian, center=False, random_state=0)
    for mu in MUS:
        models[f"hybrid, mu = {mu:g}"] = RegularizedPCA(
            args.n_components, mu=mu, laplacian=laplacian, center=False, random_state=0)
    errors = {}
    for name, model in models.items():
        model.fit(X_train)
        errors[name] = np.mean([patch_error(model, horse.vertices[pose], mask, mass)
                                for pose, mask in cases])
    chosen = f"hybrid, mu = {search.mu_:g}"
    errors[f"hybrid, mu by RegularizedPCACV ({search.mu_:g})"] = errors[chosen]

    pca = errors["PCA (mu = 0, 6 components)"]
    print(f"TOSCA horse: train on poses {train}, {len(cases)} partial poses "
          f"({args.fraction:.0%} of the vertices hidden around a random vertex), "
          f"{args.n_components} components; RegularizedPCACV took {cv_seconds:.1f} s")
    print(f"{'model':<44} | {'patch error %':>13} | {'x PCA':>6}")
    print("-" * 69)
    for name, error in errors.items():
        print(f"{name:<44} | {error:13.2f} | {error / pca:6.2f}")


if __name__ == "__main__":
    main()
