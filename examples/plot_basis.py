"""
What mu does to the basis
=========================

The basis functions themselves, on the TOSCA horse: the Laplace-Beltrami (LBO)
eigenfunctions, PCA of two poses, and the hybrid ``RegularizedPCA`` at three
values of ``mu``. Each row shows components 2, 5, 10 and 30 of one basis
(the first, the constant, is left out), coloured by their value on the
surface of the first pose.

PCA of two poses has only 6 functions, all shaped like the coordinates of the
horse, so its row stops at component 5. The LBO eigenfunctions are smooth
waves that know nothing of the poses. The hybrid keeps the data's directions
first and fills the rest with smooth functions: at small ``mu`` its leading
components are those of PCA, and as ``mu`` grows they turn into the LBO
eigenfunctions. Without the TOSCA data file the example runs on the
synthetic shape of ``make_articulated``.
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from skrpca import RegularizedPCA, cotangent_laplacian, plot_mesh, poses_to_samples
from skrpca.datasets import load_tosca_horse, make_articulated

try:
    data = load_tosca_horse()
    view = ((0, 1, 0), (0, 0, 1))  # side view: y to the right, z up
except FileNotFoundError:
    data = make_articulated(n_poses=8, resolution=6, random_state=0)
    view = ((1, 0, 0), (0, 0, 1))
vertices, faces = data.vertices, data.faces
laplacian = cotangent_laplacian((vertices[0], faces))
X_train = poses_to_samples(vertices[[0, 1]])

# %%
# Five bases
# ----------
# ``Laplacian.eigenbasis`` gives the LBO eigenfunctions; the others are fits.
shown = [1, 4, 9, 29]  # components 2, 5, 10 and 30
bases = {"LBO eigenfunctions": laplacian.eigenbasis(30)[1].T,
         "PCA (mu = 0)": RegularizedPCA(6, mu=0.0, laplacian=laplacian, center=False)
         .fit(X_train).components_}
for mu in (1e-3, 0.1, 10.0):
    model = RegularizedPCA(30, mu=mu, laplacian=laplacian, center=False, random_state=0)
    bases[f"hybrid, mu = {mu:g}"] = model.fit(X_train).components_
for name, basis in bases.items():
    print(f"{name:<20} {basis.shape[0]} functions")

# %%
# The functions on the surface
# ----------------------------
# Each function is scaled to its largest magnitude; blue is negative, red
# positive.
fig, axes = plt.subplots(len(bases), len(shown), figsize=(12, 2.4 * len(bases)))
for row, (name, basis) in zip(axes, bases.items()):
    for ax, index in zip(row, shown):
        if index < len(basis):
            values = basis[index] / np.abs(basis[index]).max()
            plot_mesh(vertices[0], faces, values, ax=ax, view=view, cmap="coolwarm",
                      vmin=-1, vmax=1)
            ax.set_title(f"{name}: {index + 1}", fontsize=9)
        else:
            ax.set_axis_off()
            ax.set_title(f"{name}: no component {index + 1}", fontsize=9)
fig.tight_layout()
# On screen, or, run as a script without a display (matplotlib's Agg backend), as
# PNG files in the working directory.
if "sphinx_gallery" in sys.modules or plt.get_backend().lower() not in ("agg", "pdf", "svg"):
    plt.show()
else:
    for number in plt.get_fignums():
        plt.figure(number).savefig(f"{Path(__file__).stem}_{number}.png", dpi=100)
        print(f"saved {Path(__file__).stem}_{number}.png")
