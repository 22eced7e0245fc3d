"""The error of new samples against mu, on pose sets and on noisy fields.

For choosing a default ``mu`` and a rule that holds with few samples. Prints,
for each data set, the error of the held-out samples at each ``mu`` of a
grid, relative to the best ``mu`` of the grid, and which ``mu`` two selection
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

The two rules: ``RegularizedPCACV`` with leave-one-pose-out (or 3-fold for
the fields) and the default score (the held-out log-likelihood), and with
``generalization_score`` (the held-out reconstruction error).

Usage::

    python benchmarks/choosing_mu.py
"""

import numpy as np
from sklearn.model_selection import KFold, LeaveOneGroupOut

from skrpca import (
    RegularizedPCA,
    RegularizedPCACV,
    cotangent_laplacian,
    generalization_score,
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
    picks = [RegularizedPCACV((n_components,), MUS, laplacian=laplacian, center=False,
                              cv=LeaveOneGroupOut(), scoring=scoring, random_state=0)
             .fit(X_train, groups=pose_groups(2)).mu_
             for scoring in (None, generalization_score)]
    return np.array(errors), picks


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
    picks = [RegularizedPCACV((n_components,), MUS, laplacian=laplacian, cv=KFold(3),
                              scoring=scoring, random_state=0).fit(X_train).mu_
             for scoring in (None, generalization_score)]
    return np.array(errors), picks


def main():
    sets = {"TOSCA horse": lambda: pose_set(load_tosca_horse()),
            "Sumner horse": lambda: pose_set(load_sumner_horse()),
            "synthetic shape": lambda: pose_set(make_articulated(n_poses=8, random_state=0)),
            "noisy fields": noisy_fields}
    print("error of new samples / error at the best mu of the grid")
    print(f"{'data':<16} | " + " | ".join(f"{mu:>7g}" for mu in MUS)
          + " | best error | CV pick (likelihood) | CV pick (reconstruction)")
    for name, run in sets.items():
        errors, picks = run()
        best = errors.min()
        print(f"{name:<16} | " + " | ".join(f"{e / best:7.3f}" for e in errors)
              + f" | {100 * best:9.3f}% | {picks[0]:>20g} | {picks[1]:>24g}", flush=True)


if __name__ == "__main__":
    main()
