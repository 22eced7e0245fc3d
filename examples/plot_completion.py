"""
Completing a partial pose
=========================

A pose of the TOSCA horse with a patch of 15% of its vertices hidden (as a
scan with a missing part), completed by ``RegularizedPCA.complete``: the
posterior mean of the hidden vertices given the visible ones. The models are
trained on two other poses (``center=False``).

``complete`` conditions, by default, the exact Gaussian ``N(mean_, C + t
W^+)`` whose covariance the basis diagonalizes: the span of the training
poses plus a smooth prior, so the hidden part follows the visible one like
the training poses do and bends smoothly where they do not. It is compared
with

- PCA (``mu = 0``, the 6 components of the training poses, its probabilistic
  PCA model): it completes with what the two poses show;
- the harmonic fill (``x_m = -W_mm^-1 W_mo x_o``, the limit ``mu -> inf``):
  smooth, with no knowledge of the shape: it spans each hole with a minimal
  membrane, so a hidden leg vanishes.

The example then shows what the posterior says beyond its mean: the
standard deviation of each hidden vertex (``return_std=True``), a few draws
from the posterior (``sample_completions``), and a completion from 20
landmarks alone. Without the TOSCA data file it runs on the synthetic shape
of ``make_articulated``.
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from skrpca import (
    RegularizedPCA,
    cotangent_laplacian,
    patch_around,
    plot_mesh,
    poses_to_samples,
    samples_to_poses,
)
from skrpca.datasets import load_tosca_horse, make_articulated

try:
    data = load_tosca_horse()
    view = ((0, 1, 0), (0, 0, 1))  # side view: y to the right, z up
except FileNotFoundError:
    data = make_articulated(n_poses=8, resolution=6, random_state=0)
    view = ((1, 0, 0), (0, 0, 1))
vertices, faces = data.vertices, data.faces
laplacian = cotangent_laplacian((vertices[0], faces))
mass = laplacian.mass
X_train = poses_to_samples(vertices[[0, 1]])

# %%
# The pose to complete
# --------------------
# A patch around a vertex of a leg is hidden: its coordinates become ``NaN``.
pose = vertices[5]
diagonal = np.linalg.norm(np.ptp(pose, axis=0))
hidden = patch_around(pose, int(np.argmin(pose[:, 2])), fraction=0.15)
partial = pose.copy()
partial[hidden] = np.nan
X = poses_to_samples(partial[np.newaxis], allow_missing=True)

# %%
# Three completions
# -----------------
# The exact model at the default ``mu = 0.01``; PCA's Gaussian is the
# truncated model of ``score`` at ``mu = 0``; at ``mu = 1e3`` the exact model
# is the harmonic fill.
model = RegularizedPCA(6, mu=0.01, laplacian=laplacian, center=False).fit(X_train)
pca = RegularizedPCA(6, mu=0.0, laplacian=laplacian, center=False).fit(X_train)
smooth = RegularizedPCA(6, mu=1e3, laplacian=laplacian, center=False).fit(X_train)
completions = {
    "exact model": samples_to_poses(model.complete(X))[0],
    "PCA": samples_to_poses(pca.complete(X, covariance="truncated"))[0],
    "harmonic fill": samples_to_poses(smooth.complete(X))[0],
}
panels = [("true pose", pose, None), ("visible part", pose, hidden.astype(float))]
for name, completed in completions.items():
    distance = 100 * np.linalg.norm(completed - pose, axis=1) / diagonal
    patch_error = np.sqrt((distance[hidden] ** 2) @ mass[hidden] / mass[hidden].sum())
    panels.append((f"{name}: {patch_error:.2f}% on the patch", completed, distance))
    print(f"{name:<14} RMS error on the hidden patch: {patch_error:.2f}% of the diagonal")

vmax = 10.0
figure, axes = plt.subplots(1, len(panels), figsize=(16, 3.8))
for ax, (title, shown, values) in zip(axes, panels):
    if title == "visible part":
        plot_mesh(shown, faces, values, ax=ax, view=view, cmap="Greys", vmin=0, vmax=1.5)
    else:
        plot_mesh(shown, faces, values, ax=ax, view=view, vmin=0, vmax=vmax)
    ax.set_title(title, fontsize=10)
figure.suptitle("A hidden patch of 15% of the vertices (dark), completed; "
                f"colour = distance to the true pose (0 to {vmax:g}% of the diagonal)")

# %%
# The uncertainty of the fill, and draws from the posterior
# ---------------------------------------------------------
# The posterior standard deviation of each coordinate; the colour is their
# root sum of squares, in % of the diagonal: zero on the visible part,
# largest far from it. The draws are whole poses from the posterior: they
# agree on the visible part and vary where the fill is uncertain. The smooth
# part of the prior, ``t W^+``, is a free field, rough at the scale of the
# mesh: a draw is the smooth mean plus that roughness, as large as the
# standard deviation says, which is why the drawn patches look crumpled.
_, std = model.complete(X, return_std=True)
spread = 100 * np.sqrt(np.sum(samples_to_poses(std)[0] ** 2, axis=1)) / diagonal
draws = model.sample_completions(X, 3, random_state=0)
figure, axes = plt.subplots(1, 4, figsize=(16, 3.8))
plot_mesh(completions["exact model"], faces, spread, ax=axes[0], view=view, cmap="magma",
          vmin=0, vmax=spread.max())
axes[0].set_title(f"posterior std (0 to {spread.max():.1f}% of the diagonal)", fontsize=10)
for k, ax in enumerate(axes[1:]):
    plot_mesh(samples_to_poses(draws[k])[0], faces, hidden.astype(float), ax=ax, view=view,
              cmap="Greys", vmin=0, vmax=1.5)
    ax.set_title(f"posterior draw {k + 1}", fontsize=10)

# %%
# Twenty landmarks
# ----------------
# The same conditional with only 20 vertices observed (a sparse set of
# landmarks, say): the rest of the surface, 99.9% of it, is filled.
rng = np.random.default_rng(0)
landmarks = rng.choice(len(pose), 20, replace=False)
sparse = np.full_like(pose, np.nan)
sparse[landmarks] = pose[landmarks]
from_landmarks = samples_to_poses(
    model.complete(poses_to_samples(sparse[np.newaxis], allow_missing=True)))[0]
distance = 100 * np.linalg.norm(from_landmarks - pose, axis=1) / diagonal
error = np.sqrt((distance**2) @ mass / mass.sum())
print(f"from 20 landmarks: RMS error {error:.2f}% of the diagonal")
figure, axes = plt.subplots(1, 2, figsize=(8, 3.8))
plot_mesh(pose, faces, ax=axes[0], view=view)
axes[0].scatter(pose[landmarks] @ np.asarray(view[0]), pose[landmarks] @ np.asarray(view[1]),
                color="crimson", s=12, zorder=3)
axes[0].set_title("true pose and the 20 landmarks", fontsize=10)
plot_mesh(from_landmarks, faces, distance, ax=axes[1], view=view, vmin=0, vmax=vmax)
axes[1].set_title(f"completed from them: {error:.2f}% RMS", fontsize=10)
# On screen, or, run as a script without a display (matplotlib's Agg backend), as
# PNG files in the working directory.
if "sphinx_gallery" in sys.modules or plt.get_backend().lower() not in ("agg", "pdf", "svg"):
    plt.show()
else:
    for number in plt.get_fignums():
        plt.figure(number).savefig(f"{Path(__file__).stem}_{number}.png", dpi=100)
        print(f"saved {Path(__file__).stem}_{number}.png")
