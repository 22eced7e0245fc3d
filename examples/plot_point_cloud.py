"""
The horse experiment on point clouds
====================================

No faces: a k-nearest-neighbour Laplacian. The same poses as in the mesh
example, but each pose is only its points: the operator is ``knn_laplacian``
of the first training pose's points (a local-Delaunay cotangent operator on a
neighbour graph), so nothing here uses the triangles. The mass of that
operator (an area per point) weighs the projection and the errors. ``mu`` is
chosen by leave-one-pose-out cross-validation on the two training poses.

The example prints the mean error of each basis and draws a test pose in the
three bases, points coloured by their distance to the true position.
"""

import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from sklearn.model_selection import GridSearchCV, LeaveOneGroupOut

from skrpca import (
    RegularizedPCA,
    knn_laplacian,
    pose_groups,
    poses_to_samples,
    relative_rms_error,
    samples_to_poses,
)
from skrpca.datasets import load_tosca_horse, make_articulated

started = time.perf_counter()

try:
    clouds = load_tosca_horse().vertices  # only the points: the faces are never read
    right, up = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
except FileNotFoundError:
    clouds = make_articulated(n_poses=8, resolution=6, random_state=0).vertices
    right, up = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
train, test = [0, 1], list(range(2, len(clouds)))
n_components = 100

# %%
# The operator of a point cloud
# -----------------------------
laplacian = knn_laplacian(clouds[train[0]], n_neighbors=30)
mass = laplacian.mass
X_train, X_test = poses_to_samples(clouds[train]), poses_to_samples(clouds[test])
print(f"{clouds.shape[1]} points per pose; Laplacian built in "
      f"{time.perf_counter() - started:.1f} s")

# %%
# The three bases
# ---------------
_, eigenvectors = eigsh(laplacian.stiffness, n_components, M=sp.diags(mass), sigma=-1e-8,
                        v0=np.ones(len(mass)))
bases = {"LBO": eigenvectors.T}
pca = RegularizedPCA(len(X_train), mu=0.0, laplacian=laplacian, center=False).fit(X_train)
bases["PCA"] = pca.components_
search = GridSearchCV(
    RegularizedPCA(n_components, laplacian=laplacian, center=False),
    {"mu": [1e-3, 1e-2, 1e-1, 1.0, 10.0]},
    cv=LeaveOneGroupOut(),
).fit(X_train, groups=pose_groups(len(train)))
bases["hybrid"] = search.best_estimator_.components_
print(f"mu chosen by leave-one-pose-out CV: {search.best_params_['mu']:g}")

# Every basis is A-orthonormal, so the projection is X A P^T P for all three.
reconstructed = {
    name: samples_to_poses((X_test * mass) @ basis.T @ basis) for name, basis in bases.items()
}
errors = {name: relative_rms_error(clouds[test], poses, mass)
          for name, poses in reconstructed.items()}
print("mean relative RMS error: " + ", ".join(
    f"{name} {100 * values.mean():.3f}%" for name, values in errors.items()))

# %%
# A test pose in the three bases
# ------------------------------
# Points drawn back to front (painter's order), coloured by their error.
shown = clouds[test[0]]
diagonal = np.linalg.norm(np.ptp(shown, axis=0))
order = np.argsort(shown @ np.cross(right, up))
distances = {name: 100 * np.linalg.norm(poses[0] - shown, axis=1) / diagonal
             for name, poses in reconstructed.items()}
vmax = np.percentile(distances["LBO"], 99)
figure, axes = plt.subplots(1, 4, figsize=(14, 4))
panels = [("true points", shown, None)] + [
    (f"{name}: {100 * errors[name][0]:.2f}%", reconstructed[name][0], distances[name])
    for name in ("LBO", "PCA", "hybrid")
]
for ax, (title, points, distance) in zip(axes, panels):
    colour = {"color": "0.5"} if distance is None else {
        "c": distance[order], "vmin": 0, "vmax": vmax}
    ax.scatter(points[order] @ right, points[order] @ up, s=0.8, linewidths=0, **colour)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(title, fontsize=10)
figure.suptitle(f"point clouds, {n_components} components: colour = distance to the true "
                f"point (0 to {vmax:.1f}% of the bounding-box diagonal)")
print(f"done in {time.perf_counter() - started:.0f} s")
# On screen, or, run as a script without a display (matplotlib's Agg backend), as
# PNG files in the working directory.
if "sphinx_gallery" in sys.modules or plt.get_backend().lower() not in ("agg", "pdf", "svg"):
    plt.show()
else:
    for number in plt.get_fignums():
        plt.figure(number).savefig(f"{Path(__file__).stem}_{number}.png", dpi=100)
        print(f"saved {Path(__file__).stem}_{number}.png")
