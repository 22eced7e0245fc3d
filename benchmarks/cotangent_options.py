"""The options of ``cotangent_laplacian``: ``mollify`` and ``intrinsic_delaunay``.

Prints three tables, each spectrum error the mean relative error of the
first 24 nonzero eigenvalues of ``W v = lambda A v`` against ``l (l + 1)``
(Voronoi mass):

1. ``mollify`` on an icosphere with a T-junction (a vertex at the midpoint
   of an edge of face 0 and the zero-area face through it; "split": face 0
   is split at that vertex as well): the error, the largest stiffness entry
   and the smallest mass;
2. ``intrinsic_delaunay`` on icospheres whose vertices are moved along the
   unit sphere by a multiple of the mean spacing (seed 0): the count of
   edges whose weight is negative (not Delaunay) before and after the flips
   (those the flips repeat, which are not flipped again), and the error with
   and without them;
3. build times on such a sphere of 81,920 faces (jitter 0.4), best of
   ``--repeat``, with libigl's ``intrinsic_delaunay_cotmatrix`` alongside when
   installed.

Usage::

    python benchmarks/cotangent_options.py
"""

import argparse
import warnings

import numpy as np
import scipy.sparse as sp

from skrpca import cotangent_laplacian
from skrpca.datasets import make_icosphere

from laplacians import best_time, optional, spectrum_error, table  # this folder's


def t_junction(level, split):
    """An icosphere with a vertex at the midpoint of the edge a-b of face 0 and a
    zero-area face (a, b, m); with ``split`` face 0 is split at m as well."""
    V, F = make_icosphere(level)
    n = len(V)
    a, b, c = F[0]
    V = np.vstack([V, (V[a] + V[b]) / 2])
    faces = [F[1:], [[a, n, c], [n, b, c]]] if split else [F]
    return V, np.vstack(faces + [[[a, b, n]]])


def jittered_sphere(level, amplitude, seed=0):
    """An icosphere whose vertices are moved along the unit sphere by ``amplitude``
    times the mean spacing."""
    V, F = make_icosphere(level)
    spacing = np.sqrt(4 * np.pi / len(V))
    V = V + amplitude * spacing * np.random.default_rng(seed).normal(size=V.shape)
    return V / np.linalg.norm(V, axis=1, keepdims=True), F


def negative_weights(stiffness):
    """Edges whose cotangent weight is negative: a positive off-diagonal entry of W."""
    upper = sp.triu(stiffness, 1).tocoo()
    return int(np.count_nonzero(upper.data > 1e-12 * np.abs(stiffness.diagonal()).max()))


def mollify_rows():
    rows = []
    for level in (3, 4):
        V, F = make_icosphere(level)
        lap = cotangent_laplacian((V, F))
        error = spectrum_error(lap.stiffness, lap.mass)
        rows.append([f"{len(V):,}, clean", "-", f"{100 * error:.3f}%", "", ""])
        cases = [(False, 0.0), (False, 1e-5), (False, 1e-3)] + ([(True, 1e-5)] if level == 3
                                                                else [])
        for split, mollify in cases:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # degenerate by construction
                lap = cotangent_laplacian(t_junction(level, split), mollify=mollify)
            rows.append([("+ split T-junction" if split else "+ T-junction"), f"{mollify:g}",
                         f"{100 * spectrum_error(lap.stiffness, lap.mass):.3f}%",
                         f"{abs(lap.stiffness).max():.4g}", f"{lap.mass.min():.2g}"])
    return rows


def delaunay_rows():
    rows = []
    for level in (3, 4):
        for amplitude in (0.2, 0.4):
            mesh = jittered_sphere(level, amplitude)
            plain = cotangent_laplacian(mesh)
            flipped = cotangent_laplacian(mesh, intrinsic_delaunay=True)
            rows.append([f"{len(mesh[0]):,}", f"{amplitude:g}", negative_weights(plain.stiffness),
                         negative_weights(flipped.stiffness),
                         f"{100 * spectrum_error(plain.stiffness, plain.mass):.3f}%",
                         f"{100 * spectrum_error(flipped.stiffness, flipped.mass):.3f}%"])
    return rows


def time_rows(repeat):
    V, F = jittered_sphere(6, 0.4)
    with warnings.catch_warnings():
        # Its 30 nearly degenerate triangles, mollified (the warning says so each time).
        warnings.simplefilter("ignore", UserWarning)
        plain, before = best_time(lambda: cotangent_laplacian((V, F)), repeat)
        flips, _ = best_time(lambda: cotangent_laplacian((V, F), intrinsic_delaunay=True),
                             repeat)
    rows = [["cotangent_laplacian", f"{plain:.3f}"],
            ["cotangent_laplacian(intrinsic_delaunay=True)", f"{flips:.3f}"]]
    igl = optional("igl")
    if igl is not None and hasattr(igl, "intrinsic_delaunay_cotmatrix"):
        seconds, _ = best_time(lambda: igl.intrinsic_delaunay_cotmatrix(V, F), repeat)
        rows.append(["igl.intrinsic_delaunay_cotmatrix", f"{seconds:.3f}"])
    print(f"\n{len(F):,} faces, {negative_weights(before.stiffness):,} negative weights")
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timing repeats (best is shown)")
    args = parser.parse_args()
    table("mollify on a T-junction", ["mesh", "mollify", "error", "max |W|", "min mass"],
          mollify_rows())
    table("intrinsic Delaunay on jittered icospheres",
          ["vertices", "jitter", "negative weights", "after the flips", "plain",
           "intrinsic Delaunay"],
          delaunay_rows())
    table("build time (s)", ["builder", "seconds"], time_rows(args.repeat))


if __name__ == "__main__":
    main()
