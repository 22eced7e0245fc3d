"""
Completing a partial pose
=========================

PCA, the LBO model and the hybrid. A pose of the TOSCA horse with a patch of
15% of its vertices hidden (as a scan with a missing part), completed by
``RegularizedPCA.complete``: the posterior mean of the hidden vertices under
each model's Gaussian, given the visible ones. The models are trained on two
other poses (``center=False``):

- PCA (``mu = 0``, the 6 components of the training poses): completes with
  what the two poses show, and cannot bend a leg they do not bend;
- the LBO model (``mu = 1e4``): any smooth function, with no knowledge of
  the shape, so the hidden part is filled by a smooth extrapolation;
- the hybrid (``mu = 0.01``): the shape of the training poses, and smooth
  departures from it.

The example prints the error of each completion on the hidden patch and
draws the true pose, the visible part, and the three completions coloured by
the distance to the true pose. Without the TOSCA data file it runs on the
synthetic shape of ``make_articulated``.
"""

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
hidden = patch_around(pose, int(np.argmin(pose[:, 2])), fraction=0.15)
partial = pose.copy()
partial[hidden] = np.nan

# %%
# Three models, three completions
# -------------------------------
models = {
    "PCA": RegularizedPCA(6, mu=0.0, laplacian=laplacian, center=False),
    "LBO model": RegularizedPCA(100, mu=1e4, laplacian=laplacian, center=False,
                                random_state=0),
    "hybrid": RegularizedPCA(100, mu=0.01, laplacian=laplacian, center=False,
                             random_state=0),
}
diagonal = np.linalg.norm(np.ptp(pose, axis=0))
panels = [("true pose", pose, None), ("visible part", pose, hidden.astype(float))]
for name, model in models.items():
    model.fit(X_train)
    X = poses_to_samples(partial[np.newaxis], allow_missing=True)
    completed = samples_to_poses(model.complete(X))[0]
    distance = 100 * np.linalg.norm(completed - pose, axis=1) / diagonal
    patch_error = np.sqrt((distance[hidden] ** 2) @ mass[hidden] / mass[hidden].sum())
    panels.append((f"{name}: {patch_error:.2f}% on the patch", completed, distance))
    print(f"{name:<10} RMS error on the hidden patch: {patch_error:.2f}% of the diagonal")

# %%
# The completions
# ---------------
vmax = 10.0
figure, axes = plt.subplots(1, len(panels), figsize=(16, 3.8))
for ax, (title, shown, values) in zip(axes, panels):
    if title == "visible part":
        plot_mesh(shown, faces, values, ax=ax, view=view, cmap="Greys", vmin=0, vmax=1.5)
    else:
        plot_mesh(shown, faces, values, ax=ax, view=view, vmin=0, vmax=vmax)
    ax.set_title(title, fontsize=10)
figure.suptitle("A hidden patch of 15% of the vertices (dark), completed by each model; "
                f"colour = distance to the true pose (0 to {vmax:g}% of the diagonal)")
plt.show()
