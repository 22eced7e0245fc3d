"""
Regularized PCA of a horse in new poses
=======================================

The paper's Figures 1 and 4. Two poses of the TOSCA horse are the training
set. The other six poses are projected onto 100 basis functions of

(a) the Laplace-Beltrami (LBO) eigenbasis of the first training pose: smooth
    functions on the surface, which follow any pose but lose the details;
(b) PCA of the training poses (their 6 coordinate functions): the details,
    but only the poses that are combinations of the training ones;
(c) the regularized (hybrid) basis of ``RegularizedPCA``, with ``mu`` chosen
    by leave-one-pose-out cross-validation on the two training poses
    (``RegularizedPCACV`` with ``LeaveOneGroupOut``, scored by the held-out
    log-likelihood and reconstruction error, and ``mu_between_scores``, the
    rule for few poses).

It prints the error of each test pose in the three bases and draws one test
pose in them, coloured by the distance to the true pose, and the test error
against ``mu``. Without the TOSCA data file it runs on the synthetic shape of
``make_articulated``.
"""

import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter
from sklearn.model_selection import LeaveOneGroupOut

from skrpca import (
    RegularizedPCA,
    RegularizedPCACV,
    cotangent_laplacian,
    generalization_score,
    log_likelihood_score,
    mu_between_scores,
    plot_mesh,
    pose_groups,
    poses_to_samples,
    relative_rms_error,
    samples_to_poses,
)
from skrpca.datasets import load_tosca_horse, make_articulated

started = time.perf_counter()

try:
    data = load_tosca_horse()
    view = ((0, 1, 0), (0, 0, 1))  # side view: y to the right, z up
except FileNotFoundError:
    data = make_articulated(n_poses=8, resolution=6, random_state=0)
    view = ((1, 0, 0), (0, 0, 1))
vertices, faces, names = data.vertices, data.faces, list(data.names)
train, test = [0, 1], list(range(2, len(names)))
n_components = 100

# %%
# The operator and the samples
# ----------------------------
# The operator of the first training pose; its mass weighs every error below.
# Rows of ``X`` are the x, y and z coordinate functions of each pose. They are
# not centred: a mean over rows would average x with y and z.
laplacian = cotangent_laplacian((vertices[train[0]], faces))
mass = laplacian.mass
X_train = poses_to_samples(vertices[train])
X_test = poses_to_samples(vertices[test])


def errors(reconstructed):
    """Per test pose: area-weighted RMS error over the bounding-box diagonal."""
    return relative_rms_error(vertices[test], samples_to_poses(reconstructed), mass)


# %%
# The three bases
# ---------------
# (a) LBO eigenbasis: ``W v = lambda A v``, ``A``-orthonormal.
lbo = laplacian.eigenbasis(n_components)[1].T
lbo_reconstructed = (X_test @ (mass[:, None] * lbo.T)) @ lbo

# (b) PCA of the training poses: mu = 0, as many components as training rows.
pca = RegularizedPCA(len(X_train), mu=0.0, laplacian=laplacian, center=False).fit(X_train)
pca_reconstructed = pca.inverse_transform(pca.transform(X_test))

# (c) mu by leave-one-pose-out CV: the three rows of a pose stay in one fold. Each
# score picks a mu; the refit takes the mu nearest to the default between the two.
search = RegularizedPCACV(
    (n_components,), (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0),
    laplacian=laplacian, center=False, cv=LeaveOneGroupOut(),
    scoring={"likelihood": log_likelihood_score, "reconstruction": generalization_score},
    refit=mu_between_scores,
)
search.fit(X_train, groups=pose_groups(len(train)))
hybrid = search.best_estimator_
hybrid_reconstructed = hybrid.inverse_transform(hybrid.transform(X_test))

results = {
    "LBO": errors(lbo_reconstructed),
    "PCA": errors(pca_reconstructed),
    f"hybrid (mu={hybrid.mu:g})": errors(hybrid_reconstructed),
}
print(f"{'pose':<10}" + "".join(f"{label:>18}" for label in results))
for i, p in enumerate(test):
    print(f"{names[p]:<10}" + "".join(f"{100 * e[i]:>17.3f}%" for e in results.values()))
print(f"{'mean':<10}" + "".join(f"{100 * e.mean():>17.3f}%" for e in results.values()))

# %%
# One test pose in the three bases
# --------------------------------
# Coloured by the distance of each vertex to its true position.
shown = 0
diagonal = np.linalg.norm(np.ptp(vertices[test[shown]], axis=0))
panels = [("true pose", vertices[test[shown]], None)]
for label, reconstructed in zip(results, (lbo_reconstructed, pca_reconstructed,
                                          hybrid_reconstructed)):
    pose = samples_to_poses(reconstructed)[shown]
    distance = 100 * np.linalg.norm(pose - vertices[test[shown]], axis=1) / diagonal
    panels.append((f"{label}: {100 * results[label][shown]:.2f}%", pose, distance))
vmax = np.percentile(panels[1][2], 99)
figure, axes = plt.subplots(1, 4, figsize=(14, 4))
for ax, (title, pose, distance) in zip(axes, panels):
    plot_mesh(pose, faces, distance, ax=ax, view=view, vmin=0, vmax=vmax)
    ax.set_title(title, fontsize=10)
figure.suptitle(f"{names[test[shown]]}: colour = distance to the true pose "
                f"(0 to {vmax:.1f}% of the bounding-box diagonal)")

# %%
# The test error against mu
# -------------------------
# Shown, not used to choose ``mu``: the choice above saw only the training
# poses.
mus = np.array(search.cv_results_["param_mu"], dtype=float)


def hybrid_test_error(mu):
    model = RegularizedPCA(n_components, mu=mu, laplacian=laplacian, center=False)
    model.fit(X_train)
    return errors(model.inverse_transform(model.transform(X_test))).mean()


test_curve = [hybrid_test_error(mu) for mu in mus]
figure, ax = plt.subplots(figsize=(6.4, 4.2))
ax.semilogx(mus, 100 * np.array(test_curve), "o-", label="hybrid, test poses")
ax.axhline(100 * results["LBO"].mean(), color="tab:green", ls=":", label="LBO basis")
ax.axhline(100 * results["PCA"].mean(), color="tab:red", ls=":", label="PCA")
ax.axvline(hybrid.mu, color="0.5", lw=0.8, label="chosen by CV")
ax.set_yscale("log")
ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
ax.yaxis.set_minor_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
ax.set_xlabel("mu")
ax.set_ylabel("mean relative RMS error (%)")
ax.legend(fontsize=8)
figure.tight_layout()
print(f"done in {time.perf_counter() - started:.0f} s")
# On screen, or, run as a script without a display (matplotlib's Agg backend), as
# PNG files in the working directory.
if "sphinx_gallery" in sys.modules or plt.get_backend().lower() not in ("agg", "pdf", "svg"):
    plt.show()
else:
    for number in plt.get_fignums():
        plt.figure(number).savefig(f"{Path(__file__).stem}_{number}.png", dpi=100)
        print(f"saved {Path(__file__).stem}_{number}.png")
