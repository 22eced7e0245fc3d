"""
Why the constants are kept
==========================

The error against ``mu`` with and without the constants. The paper's prior
``W^+`` gives the constant functions zero variance. For coordinate functions
the constant is a translation, so at large ``mu``, where the prior dominates,
a basis without it cannot place the shape. ``keep_constants=True`` (the
default) keeps the constants first, the limit of the proper prior
``(W + eps A)^-1``; the error then rises smoothly to that of the LBO basis.

Trains on the first two poses of the TOSCA horse (the synthetic shape of
``make_articulated`` without the data file), projects the others onto 100
components for ``mu`` from 1e-3 to 1e3, prints the mean relative RMS error
for both settings and plots it.
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from skrpca import (
    RegularizedPCA,
    cotangent_laplacian,
    poses_to_samples,
    relative_rms_error,
    samples_to_poses,
)
from skrpca.datasets import load_tosca_horse, make_articulated

try:
    data = load_tosca_horse()
except FileNotFoundError:
    data = make_articulated(n_poses=8, resolution=6, random_state=0)
vertices, faces = data.vertices, data.faces
laplacian = cotangent_laplacian((vertices[0], faces))
X_train = poses_to_samples(vertices[:2])
X_test = poses_to_samples(vertices[2:])

# %%
# Fit with and without the constants
# ----------------------------------
mus = [1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3]
errors = {}
for keep in (True, False):
    errors[keep] = []
    for mu in mus:
        model = RegularizedPCA(100, mu=mu, laplacian=laplacian, center=False,
                               keep_constants=keep, random_state=0).fit(X_train)
        projected = samples_to_poses(model.inverse_transform(model.transform(X_test)))
        error = relative_rms_error(vertices[2:], projected, laplacian.mass)
        errors[keep].append(100 * float(np.mean(error)))

print(f"{'mu':>8} | keep_constants=True | keep_constants=False   (mean error, % of diagonal)")
for i, mu in enumerate(mus):
    print(f"{mu:>8g} | {errors[True][i]:19.2f} | {errors[False][i]:20.2f}")

# %%
# The test error against mu
# -------------------------
figure, ax = plt.subplots(figsize=(6, 4))
ax.loglog(mus, errors[True], "o-", label="keep_constants=True (default)")
ax.loglog(mus, errors[False], "s--", label="keep_constants=False (W^+ as in the paper)")
ax.set_xlabel("mu")
ax.set_ylabel("test error (% of bounding-box diagonal)")
ax.set_title("2 training poses, 100 components")
ax.grid(True, which="both", alpha=0.3)
ax.legend()
figure.tight_layout()
# On screen, or, run as a script without a display (matplotlib's Agg backend), as
# PNG files in the working directory.
if "sphinx_gallery" in sys.modules or plt.get_backend().lower() not in ("agg", "pdf", "svg"):
    plt.show()
else:
    for number in plt.get_fignums():
        plt.figure(number).savefig(f"{Path(__file__).stem}_{number}.png", dpi=100)
        print(f"saved {Path(__file__).stem}_{number}.png")
