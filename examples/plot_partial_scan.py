"""
A partial scan: align, fill, write
==================================

The workflow for a scan that is already in correspondence with a template
(vertex ``i`` of the scan is vertex ``i`` of the template) but has parts
missing and sits wherever the scanner put it:

1. **align** it rigidly to the training poses on the vertices it has
   (``procrustes_align`` skips the missing ones, marked ``NaN``);
2. **fill** the missing vertices with their posterior mean under the model
   (``RegularizedPCA.complete``), with their posterior standard deviation
   (``return_std=True``);
3. **write** the completed shape with its uncertainty as a PLY file
   (``write_mesh``), which ``read_mesh``, ParaView, MeshLab or trimesh read
   back with the values.

The scan here is a pose of the TOSCA horse, moved by a random rigid motion,
with a patch of 20% of its vertices and a scattering of 5% more removed. The
model is trained on two other poses. Without the TOSCA data file it runs on
the synthetic shape of ``make_articulated``.
"""

import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from scipy.spatial.transform import Rotation

from skrpca import (
    RegularizedPCA,
    cotangent_laplacian,
    patch_around,
    plot_mesh,
    poses_to_samples,
    procrustes_align,
    read_mesh,
    samples_to_poses,
    write_mesh,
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
model = RegularizedPCA(100, mu=0.01, laplacian=laplacian, center=False)
model.fit(poses_to_samples(vertices[[0, 1]]))

# %%
# The scan
# --------
# A pose moved by a random rotation and translation, with parts missing.
rng = np.random.default_rng(0)
truth = vertices[5]
motion = Rotation.random(random_state=1).as_matrix()
shift = rng.normal(size=3)
scan = truth @ motion.T + shift
missing = patch_around(truth, int(np.argmin(truth[:, 2])), fraction=0.2)
missing |= rng.random(len(truth)) < 0.05
scan[missing] = np.nan
print(f"scan: {np.count_nonzero(~missing)} of {len(scan)} vertices observed")

# %%
# Align, then fill
# ----------------
# The scan is aligned to the first training pose on the vertices it has; the
# missing ones stay ``NaN`` until ``complete`` fills them.
aligned, rotations, translations = procrustes_align(
    scan[np.newaxis], reference=vertices[0], weights=laplacian.mass, return_transforms=True)
aligned = aligned[0]
X_scan = poses_to_samples(aligned[np.newaxis], allow_missing=True)
filled, std = model.complete(X_scan, return_std=True)
completed = samples_to_poses(filled)[0]
spread = np.linalg.norm(samples_to_poses(std)[0], axis=1)  # per vertex, x, y, z together

# The error against the true pose, moved by the same motions as the scan.
reference = (truth @ motion.T + shift) @ rotations[0].T + translations[0]
diagonal = np.linalg.norm(np.ptp(reference, axis=0))
error = np.linalg.norm(completed - reference, axis=1)
mass = laplacian.mass[missing]
rms = np.sqrt((error[missing] ** 2) @ mass / mass.sum())
print(f"RMS error on the missing vertices: {100 * rms / diagonal:.2f}% of the diagonal; "
      f"mean posterior std there {100 * spread[missing].mean() / diagonal:.2f}%")

# %%
# Write, and read back
# --------------------
# The completed shape as a PLY file, with two named values per vertex: the
# posterior standard deviation and whether the vertex was observed.
folder = Path(tempfile.mkdtemp())
path = folder / "completed_scan.ply"
write_mesh(path, completed, faces, np.column_stack([spread, ~missing]),
           name=["posterior_std", "observed"])
mesh = read_mesh(path)
print(f"wrote {path}: {len(mesh.vertices)} vertices, values {sorted(mesh.values)}")
assert np.allclose(mesh.vertices, completed) and np.allclose(mesh.values["posterior_std"],
                                                             spread)

figure, axes = plt.subplots(1, 3, figsize=(13, 4.4))
plot_mesh(reference, faces, missing.astype(float), ax=axes[0], view=view, cmap="Greys",
          vmin=0, vmax=2)
axes[0].set_title("the scan, aligned (missing parts dark)", fontsize=10)
plot_mesh(completed, faces, 100 * spread / diagonal, ax=axes[1], view=view, vmin=0)
axes[1].set_title("completed; colour = posterior std (% of diagonal)", fontsize=10)
plot_mesh(completed, faces, 100 * error / diagonal, ax=axes[2], view=view, vmin=0,
          vmax=10)
axes[2].set_title(f"error: {100 * rms / diagonal:.2f}% RMS on the missing part",
                  fontsize=10)
figure.tight_layout()
# On screen, or, run as a script without a display (matplotlib's Agg backend), as
# PNG files in the working directory.
if "sphinx_gallery" in sys.modules or plt.get_backend().lower() not in ("agg", "pdf", "svg"):
    plt.show()
else:
    for number in plt.get_fignums():
        plt.figure(number).savefig(f"{Path(__file__).stem}_{number}.png", dpi=100)
        print(f"saved {Path(__file__).stem}_{number}.png")
