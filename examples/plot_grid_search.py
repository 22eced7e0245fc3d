"""
Tuning mu and n_components with RegularizedPCACV
================================================

Cross-validated by pose. All 8 poses of the TOSCA horse, as 24 coordinate
functions (``center=False``), in a 5 x 5 grid over ``mu`` and
``n_components`` with ``GroupKFold(4)``: each fold holds out two whole poses,
so the score says how well the basis represents poses it has not seen. The
score is ``generalization_score``, minus the mean ``A``-weighted RMS
reconstruction error of the held-out coordinate functions (the default, the
held-out log-likelihood, would also weigh the model's variances).
``RegularizedPCACV`` solves the whole grid in one Krylov basis, for a small
multiple of one fit; ``GridSearchCV(RegularizedPCA(...))`` gives the same
scores for one fit per candidate and fold.

The example prints the time of the search and the table of cross-validated
errors, and plots them against ``mu``, one curve per ``n_components``.
Without the TOSCA data file it runs on the synthetic shape of
``make_articulated``.
"""

import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from sklearn.model_selection import GroupKFold

from skrpca import (
    RegularizedPCACV,
    cotangent_laplacian,
    generalization_score,
    pose_groups,
    poses_to_samples,
)
from skrpca.datasets import load_tosca_horse, make_articulated

try:
    data = load_tosca_horse()
except FileNotFoundError:
    data = make_articulated(n_poses=8, resolution=6, random_state=0)
X = poses_to_samples(data.vertices)
groups = pose_groups(len(data.vertices))
laplacian = cotangent_laplacian((data.vertices[0], data.faces))

# %%
# The search
# ----------
grid = {"mu": [1e-3, 1e-2, 1e-1, 1.0, 10.0], "n_components": [20, 40, 60, 80, 100]}
search = RegularizedPCACV(grid["n_components"], grid["mu"], laplacian=laplacian,
                          center=False, cv=GroupKFold(4), scoring=generalization_score,
                          random_state=0)
started = time.perf_counter()
search.fit(X, groups=groups)
print(f"{len(search.cv_results_['params'])} candidates x {search.n_splits_} folds in "
      f"{time.perf_counter() - started:.1f} s; best {search.best_params_}")

# %%
# The cross-validated error
# -------------------------
# score = -mean RMS error of a held-out coordinate function, here in % of the
# size of the shape.
diagonal = np.linalg.norm(np.ptp(data.vertices[0], axis=0))
scores = search.cv_results_["mean_test_score"].reshape(len(grid["mu"]), len(grid["n_components"]))
rms = 100 * -scores / diagonal

figure, ax = plt.subplots(figsize=(6, 4.2))
for j, n_components in enumerate(grid["n_components"]):
    ax.semilogx(grid["mu"], rms[:, j], "o-", label=f"{n_components} components")
ax.set_xlabel("mu")
ax.set_ylabel("held-out RMS error per coordinate (% of diagonal)")
ax.set_title(f"GroupKFold(4) by pose, {data.vertices.shape[1]} vertices")
ax.grid(True, which="both", alpha=0.3)
ax.legend()
figure.tight_layout()
for mu, row in zip(grid["mu"], rms):
    print(f"mu={mu:<6g} " + "  ".join(f"{value:5.2f}%" for value in row))
# On screen, or, run as a script without a display (matplotlib's Agg backend), as
# PNG files in the working directory.
if "sphinx_gallery" in sys.modules or plt.get_backend().lower() not in ("agg", "pdf", "svg"):
    plt.show()
else:
    for number in plt.get_fignums():
        plt.figure(number).savefig(f"{Path(__file__).stem}_{number}.png", dpi=100)
        print(f"saved {Path(__file__).stem}_{number}.png")
