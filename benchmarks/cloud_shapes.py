"""Point clouds of simple shapes with holes, rims and thin parts: cells, areas, spectra.

Prints one table, a row per cloud, for :func:`knn_laplacian` and, when installed,
robust_laplacian's ``point_cloud_laplacian`` (defaults):

- ``annulus``: the annulus of radii 0.5 and 1 sampled on rings (rings x points
  around), against the cotangent mesh of the same points: the inner rim's cells
  over the mesh's (the farthest from 1), and the mean relative error of the first
  10 nonzero eigenvalues against the mesh's;
- ``open tube``: a tube of radius 1 and length 2 sampled in rings (points around
  x rings): the rim's cells over the mesh's half cells (their mean), and the first
  7 nonzero eigenvalues against the tube's ``k^2 + (pi n / 2)^2``, the cotangent
  mesh of the same points too;
- ``thin torus``: uniform random points of a torus of ring radius 2 and tube
  radius 0.1 (seed 0): the mass sum over the area;
- ``square, 3 holes``: uniform random points of the unit square outside three
  discs (6,000 drawn, seed 43): the mass sum over the area.

Usage::

    python benchmarks/cloud_shapes.py
"""

import numpy as np

from skrpca import cotangent_laplacian, knn_laplacian

from laplacians import optional  # this folder's
from point_clouds import print_markdown, spectrum


def rings(radii, n_around, lift):
    """Points on rings (one per radius or height), and the faces of their mesh."""
    angle = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    R, T = np.meshgrid(radii, angle, indexing="ij")
    P = lift(R.ravel(), T.ravel())
    index = np.arange(R.size).reshape(R.shape)
    a, b = index[:-1], np.roll(index, -1, axis=1)[:-1]
    c, d = np.roll(index, -1, axis=1)[1:], index[1:]
    faces = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3),
                            np.stack([a, c, b], -1).reshape(-1, 3)])
    return P, faces


def annulus(n_rings, n_around):
    return rings(np.linspace(0.5, 1.0, n_rings), n_around,
                 lambda r, t: np.column_stack([r * np.cos(t), r * np.sin(t), 0 * r]))


def open_tube(n_around, n_rings):
    return rings(np.linspace(0.0, 2.0, n_rings), n_around,
                 lambda h, t: np.column_stack([np.cos(t), np.sin(t), h]))


def tube_spectrum(count):
    values = [k**2 + (np.pi * n / 2) ** 2 for k in range(5) for n in range(5)
              for _ in range(1 if k == 0 else 2)]
    return np.sort(values)[1:count + 1]


def torus(n_points, tube, ring=2.0, seed=0):
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 2 * np.pi, (2, 4 * n_points))
    keep = rng.uniform(0, 1, 4 * n_points) < (ring + tube * np.cos(v)) / (ring + tube)
    u, v = u[keep][:n_points], v[keep][:n_points]
    P = np.c_[(ring + tube * np.cos(v)) * np.cos(u), (ring + tube * np.cos(v)) * np.sin(u),
              tube * np.sin(v)]
    return P, 4 * np.pi**2 * ring * tube


def square_with_holes(n_points, seed):
    xy = np.random.default_rng(seed).uniform(0, 1, (n_points, 2))
    centres = np.array([[0.3, 0.3], [0.7, 0.6], [0.3, 0.75]])
    radii = np.array([0.12, 0.15, 0.08])
    keep = np.all(np.linalg.norm(xy[:, None] - centres, axis=2) > radii, axis=1)
    return np.column_stack([xy[keep], np.zeros(keep.sum())]), 1 - np.pi * np.sum(radii**2)


def builders():
    out = {"knn_laplacian": lambda P: knn_laplacian(P)}
    robust = optional("robust_laplacian")
    if robust is not None:
        out["robust_laplacian"] = lambda P: robust.point_cloud_laplacian(P)
    return out


def stiffness_mass(operator):
    if isinstance(operator, tuple):
        return operator[0], np.asarray(operator[1].diagonal())
    return operator.stiffness, operator.mass


def error(values, reference):
    return f"{100 * np.mean(np.abs(values - reference) / reference):.2f}%"


def rows():
    make = builders()
    out = []
    for n_rings, n_around in ((6, 30), (15, 80), (30, 160)):
        P, faces = annulus(n_rings, n_around)
        mesh = cotangent_laplacian((P, faces))
        reference = spectrum(mesh.stiffness, mesh.mass, 10)
        rim = np.isclose(np.hypot(P[:, 0], P[:, 1]), 0.5)
        for name, build in make.items():
            W, mass = stiffness_mass(build(P))
            ratio = mass[rim] / mesh.mass[rim]
            worst = ratio[np.argmax(np.abs(ratio - 1))]
            out.append([f"annulus {n_rings} x {n_around}", name, f"{worst:.2f}",
                        f"{mass.sum() / mesh.mass.sum():.3f}",
                        error(spectrum(W, mass, 10), reference)])
    for n_around, n_rings in ((30, 15), (30, 30)):
        P, faces = open_tube(n_around, n_rings)
        mesh = cotangent_laplacian((P, faces))
        rim = (P[:, 2] == 0) | (P[:, 2] == 2)
        out.append([f"open tube {n_around} x {n_rings}", "its cotangent mesh", "1.00", "1.000",
                    error(spectrum(mesh.stiffness, mesh.mass, 7), tube_spectrum(7))])
        for name, build in make.items():
            W, mass = stiffness_mass(build(P))
            out.append([f"open tube {n_around} x {n_rings}", name,
                        f"{np.mean(mass[rim] / mesh.mass[rim]):.2f}",
                        f"{mass.sum() / mesh.mass.sum():.3f}",
                        error(spectrum(W, mass, 7), tube_spectrum(7))])
    for label, (P, area) in (("thin torus", torus(6000, 0.1)), ("thin torus", torus(3000, 0.1)),
                             ("square, 3 holes", square_with_holes(6000, 43))):
        for name, build in make.items():
            _, mass = stiffness_mass(build(P))
            out.append([f"{label} ({len(P):,})", name, "", f"{mass.sum() / area:.3f}", ""])
    return out


def main():
    print_markdown(["cloud", "builder", "rim cells / mesh's", "mass / area", "spectrum error"],
                   rows())


if __name__ == "__main__":
    main()
