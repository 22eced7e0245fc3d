"""Build time and sphere-spectrum accuracy of the mesh and point-cloud Laplacians.

Prints five tables:

1. ``cotangent_laplacian`` build time on a torus grid with up to 1M faces
   (libigl's ``cotmatrix`` + ``massmatrix`` alongside, when installed);
2. the k-nearest-neighbour query on 100k points: scipy's ``cKDTree`` against
   open3d's ``KDTreeFlann`` (one query per point) and its tensor
   ``NearestNeighborSearch``, when installed;
3. ``knn_laplacian`` build time, with robust_laplacian's
   ``point_cloud_laplacian`` (Sharp & Crane 2020) alongside, when installed;
4. the mean relative error of the first 24 nonzero eigenvalues against
   ``l (l + 1)`` on uniform random points of the unit sphere (and on
   icospheres for the cotangent Laplacian), with the mass sum over the area,
   and on 8,000 of those points moved radially by Gaussian noise of 0.05,
   0.1 and 0.2 times their spacing ``sqrt(4 pi / n)``, the side of a square
   of a point's share of the area;
5. the open unit square (uniform random points, free boundary): the mass sum
   and the mean relative error of the first 15 nonzero Neumann eigenvalues
   against ``pi^2 (i^2 + j^2)``, for ``knn_laplacian`` and robust_laplacian.

Times are the best of ``--repeat`` runs; ``--accuracy`` prints tables 4 and
5 only. ``--plot PATH`` saves the error
against the number of points as a PNG (needs matplotlib).

Usage::

    python benchmarks/laplacians.py
    python benchmarks/laplacians.py --quick
    python benchmarks/laplacians.py --accuracy
    python benchmarks/laplacians.py --plot docs/images/laplacian_convergence.png
"""

import argparse
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree

from skrpca import Laplacian, cotangent_laplacian, knn_laplacian

SPHERE_EIGENVALUES = np.repeat([2.0, 6.0, 12.0, 20.0], [3, 5, 7, 9])


def optional(name):
    try:
        return __import__(name)
    except ImportError:
        return None


def best_time(function, repeat):
    """Smallest wall time of ``repeat`` calls, and the last result."""
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def torus(n_around, n_tube):
    """A torus grid with ``2 * n_around * n_tube`` triangles."""
    u, v = np.meshgrid(
        np.arange(n_around) * 2 * np.pi / n_around,
        np.arange(n_tube) * 2 * np.pi / n_tube,
        indexing="ij",
    )
    V = np.stack(
        [(2 + np.cos(v)) * np.cos(u), (2 + np.cos(v)) * np.sin(u), np.sin(v)], axis=-1
    ).reshape(-1, 3)
    a = np.arange(n_around * n_tube).reshape(n_around, n_tube)
    b = np.roll(a, -1, axis=0)
    c = np.roll(a, -1, axis=1)
    d = np.roll(b, -1, axis=1)
    F = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return V, F


def sphere_points(n_points, seed):
    P = np.random.default_rng(seed).standard_normal((n_points, 3))
    return P / np.linalg.norm(P, axis=1, keepdims=True)


def spectrum_error(stiffness, mass):
    """Mean relative error of the first 24 nonzero eigenvalues against l (l + 1)."""
    values = eigsh(stiffness, 25, M=sp.diags(mass), sigma=-1e-8, which="LM")[0]
    values = np.sort(values)[1:]
    return float(np.mean(np.abs(values - SPHERE_EIGENVALUES) / SPHERE_EIGENVALUES))


def table(title, header, rows):
    print(f"\n{title}")
    widths = [max(len(str(x)) for x in column) for column in zip(header, *rows)]
    for line in [header, ["-" * w for w in widths], *rows]:
        print("  ".join(str(x).rjust(w) for x, w in zip(line, widths)))


def mesh_times(sizes, repeat):
    igl = optional("igl")
    rows = []
    for n_around, n_tube in sizes:
        V, F = torus(n_around, n_tube)
        ours, _ = best_time(lambda: cotangent_laplacian((V, F)), repeat)
        row = [f"{len(F):,}", f"{len(V):,}", f"{ours:.3f}"]
        if igl is not None:
            F64 = F.astype(np.int64)
            theirs, _ = best_time(
                lambda: (
                    igl.cotmatrix(V, F64),
                    igl.massmatrix(V, F64, igl.MASSMATRIX_TYPE_VORONOI),
                ),
                repeat,
            )
            row += [f"{theirs:.3f}", f"{ours / theirs:.2f}"]
        rows.append(row)
    header = ["faces", "vertices", "skrpca s"] + (["libigl s", "ratio"] if igl else [])
    table("cotangent_laplacian build time (torus grid, voronoi mass)", header, rows)


def neighbor_query_times(n_points, k, repeat):
    P = sphere_points(n_points, seed=0)
    rows = []
    for workers in (1, -1):
        seconds, _ = best_time(lambda: cKDTree(P).query(P, k + 1, workers=workers), repeat)
        rows.append([f"scipy cKDTree (workers={workers})", f"{seconds:.3f}"])
    o3d = optional("open3d")
    if o3d is not None:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))

        def flann():
            tree = o3d.geometry.KDTreeFlann(cloud)
            return [tree.search_knn_vector_3d(p, k + 1)[1] for p in P]

        seconds, _ = best_time(flann, repeat)
        rows.append(["open3d KDTreeFlann (a query per point)", f"{seconds:.3f}"])

        def tensor_search():
            points = o3d.core.Tensor(P)
            search = o3d.core.nns.NearestNeighborSearch(points)
            search.knn_index()
            return search.knn_search(points, k + 1)[0].numpy()

        seconds, _ = best_time(tensor_search, repeat)
        rows.append(["open3d core.nns NearestNeighborSearch", f"{seconds:.3f}"])
    table(f"{k + 1}-nearest-neighbour query, {n_points:,} points", ["backend", "seconds"], rows)


def point_cloud_times(sizes, repeat):
    robust = optional("robust_laplacian")
    rows = []
    for n_points in sizes:
        P = sphere_points(n_points, seed=n_points)
        ours, _ = best_time(lambda: knn_laplacian(P, n_jobs=-1), repeat)
        row = [f"{n_points:,}", f"{ours:.3f}"]
        if robust is not None:
            theirs, _ = best_time(lambda: robust.point_cloud_laplacian(P), repeat)
            row += [f"{theirs:.3f}"]
        rows.append(row)
    header = ["points", "knn_laplacian s"] + (["robust_laplacian s"] if robust else [])
    table("point-cloud Laplacian build time (unit sphere, n_neighbors=30)", header, rows)


def sphere_errors(sizes, levels):
    robust = optional("robust_laplacian")
    results = {"knn_laplacian": [], "robust_laplacian": [], "cotangent_laplacian": []}
    rows = []
    for n_points in sizes:
        P = sphere_points(n_points, seed=n_points)
        lap = knn_laplacian(P)
        ours = spectrum_error(lap.stiffness, lap.mass)
        results["knn_laplacian"].append((n_points, ours))
        row = [f"{n_points:,}", f"{100 * ours:.3f}", f"{lap.mass.sum() / (4 * np.pi):.4f}"]
        if robust is not None:
            L, M = robust.point_cloud_laplacian(P)
            theirs = Laplacian(L, M)
            error = spectrum_error(theirs.stiffness, theirs.mass)
            results["robust_laplacian"].append((n_points, error))
            row += [f"{100 * error:.3f}", f"{theirs.mass.sum() / (4 * np.pi):.4f}"]
        rows.append(row)
    header = ["points", "knn_laplacian %", "mass/area"]
    header += ["robust_laplacian %", "mass/area"] if robust else []
    table(
        "sphere spectrum: mean relative error of eigenvalues 1-24 vs l(l+1), random points",
        header,
        rows,
    )

    noisy_sphere_errors(8000, (0.05, 0.1, 0.2))

    o3d = optional("open3d")
    if o3d is None:
        return results
    rows = []
    for level in levels:
        mesh = o3d.geometry.TriangleMesh.create_icosahedron().subdivide_midpoint(level)
        V = np.asarray(mesh.vertices)
        V = V / np.linalg.norm(V, axis=1, keepdims=True)
        lap = cotangent_laplacian((V, np.asarray(mesh.triangles)))
        error = spectrum_error(lap.stiffness, lap.mass)
        results["cotangent_laplacian"].append((lap.n_vertices, error))
        rows.append(
            [f"{lap.n_vertices:,}", f"{100 * error:.3f}", f"{lap.mass.sum() / (4 * np.pi):.4f}"]
        )
    table(
        "sphere spectrum: cotangent_laplacian on icospheres",
        ["vertices", "error %", "mass/area"],
        rows,
    )
    return results


def noisy_sphere_errors(n_points, levels):
    """The sphere table's spectrum error with radial noise of ``levels`` times the spacing."""
    robust = optional("robust_laplacian")
    P = sphere_points(n_points, seed=n_points)
    spacing = np.sqrt(4 * np.pi / n_points)
    rng = np.random.default_rng(0)
    rows = []
    for level in levels:
        noisy = P * (1 + level * spacing * rng.standard_normal((n_points, 1)))
        lap = knn_laplacian(noisy)
        row = [f"{level:g}", f"{100 * spectrum_error(lap.stiffness, lap.mass):.3f}"]
        if robust is not None:
            theirs = Laplacian(*robust.point_cloud_laplacian(noisy))
            row.append(f"{100 * spectrum_error(theirs.stiffness, theirs.mass):.3f}")
        rows.append(row)
    header = ["noise / spacing", "knn_laplacian %"] + (["robust_laplacian %"] if robust else [])
    table(f"sphere spectrum with radial noise, {n_points:,} random points", header, rows)


def square_neumann_eigenvalues(count):
    """The first ``count`` nonzero Neumann eigenvalues of the unit square."""
    i, j = np.meshgrid(np.arange(count), np.arange(count))
    return np.sort(np.pi**2 * (i**2 + j**2).ravel())[1 : count + 1]


def square_error(stiffness, mass, count=15):
    """Mean relative error of the first ``count`` nonzero eigenvalues on the unit square."""
    values = eigsh(stiffness, count + 1, M=sp.diags(mass), sigma=-1e-6, which="LM")[0]
    expected = square_neumann_eigenvalues(count)
    return float(np.mean(np.abs(np.sort(values)[1:] - expected) / expected))


def square_errors(sizes):
    robust = optional("robust_laplacian")
    rows = []
    for n_points in sizes:
        xy = np.random.default_rng(n_points).uniform(0, 1, (n_points, 2))
        P = np.column_stack([xy, np.zeros(n_points)])
        lap = knn_laplacian(P)
        row = [f"{n_points:,}", f"{lap.mass.sum():.4f}",
               f"{100 * square_error(lap.stiffness, lap.mass):.2f}"]
        if robust is not None:
            theirs = Laplacian(*robust.point_cloud_laplacian(P))
            row += [f"{theirs.mass.sum():.4f}",
                    f"{100 * square_error(theirs.stiffness, theirs.mass):.2f}"]
        rows.append(row)
    header = ["points", "knn_laplacian area", "error %"]
    header += ["robust_laplacian area", "error %"] if robust else []
    table(
        "open unit square: mass sum (area 1) and mean relative error of Neumann "
        "eigenvalues 1-15 vs pi^2 (i^2 + j^2), random points",
        header,
        rows,
    )


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {
        "knn_laplacian": ("o-", "knn_laplacian (random points)"),
        "robust_laplacian": ("s--", "robust_laplacian point_cloud_laplacian (random points)"),
        "cotangent_laplacian": ("^:", "cotangent_laplacian (icosphere mesh)"),
    }
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, points in results.items():
        if points:
            n, error = np.array(points).T
            style, label = styles[name]
            ax.loglog(n, 100 * error, style, label=label)
    ax.axhline(2.0, color="gray", lw=0.8, ls="-.", label="2% error")
    ax.set_xlabel("number of points / vertices")
    ax.set_ylabel("mean relative error of eigenvalues 1-24 (%)")
    ax.set_title("Unit sphere: discrete spectrum against l(l+1)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"\nsaved {path}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, one repeat")
    parser.add_argument("--repeat", type=int, default=3, help="timing repeats (best is shown)")
    parser.add_argument("--plot", metavar="PATH", help="save the convergence plot as a PNG")
    parser.add_argument("--accuracy", action="store_true",
                        help="the sphere and square accuracy tables only")
    args = parser.parse_args()
    repeat = 1 if args.quick else args.repeat

    mesh_sizes = [(250, 250), (500, 500), (1000, 500)]
    cloud_sizes = [10_000, 32_000, 100_000]
    error_sizes = [2000, 4000, 8000, 16000, 32000]
    levels = [3, 4, 5, 6]
    if args.quick:
        mesh_sizes, cloud_sizes, error_sizes, levels = (
            mesh_sizes[:1],
            cloud_sizes[:1],
            [2000, 8000],
            [3, 4],
        )

    if not args.accuracy:
        mesh_times(mesh_sizes, repeat)
        neighbor_query_times(100_000 if not args.quick else 10_000, 30, repeat)
        point_cloud_times(cloud_sizes, repeat)
    results = sphere_errors(error_sizes, levels)
    square_errors([2000, 8000] if args.quick else [2000, 8000, 32000])
    if args.plot:
        plot(results, args.plot)


if __name__ == "__main__":
    main()
