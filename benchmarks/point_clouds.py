"""Point clouds of real shapes: their spectra, and the hybrid basis from a cloud against a mesh's.

Two tables. The first (``--table spectrum``) is the mean relative error of
the first 30 nonzero eigenvalues of ``W v = lambda A v`` on a point cloud
against the same eigenvalues of a cotangent mesh of the same surface
(shift-invert ``eigsh`` near 0), for :func:`knn_laplacian` and for
robust_laplacian's ``point_cloud_laplacian`` (defaults), with the mass sum
over the mesh's area and the build times. Its clouds:

- pose 0 of each shipped horse: all its vertices, random 25% and 10% of them
  (seed 0), and a non-uniform sampling: every vertex of the front half (along
  the longest principal axis) and 10% of the back half; the reference is the
  horse's full mesh;
- ``thin torus``: 3,000 points of a torus of ring radius 2 and tube radius
  0.05, about the spacing of the points (0.036), drawn from the vertices of a
  fine grid mesh (800 x 32) with probability proportional to their areas; the
  reference is that mesh;
- ``closed slab``: 4,000 points of the flattened ellipsoid of semi-axes 1, 1
  and 0.015, a closed sheet 0.03 thick, about the spacing of the points
  (0.04), drawn in the same way from a fine latitude-longitude mesh
  (400 x 200).

The second table (``--table hybrid``) is the hybrid basis on held-out poses.
Each case is a pose set with one connectivity, built from what skrpca ships:

- ``tosca-5k`` and ``sumner-5k``: the horses with their vertices subsampled to
  5,000 points (farthest-point sampling along the mesh's edges) and meshed
  again on those points (the dual of the geodesic Voronoi regions of the
  samples on the full mesh: a triangle of samples for every triangle whose
  three vertices fall in three regions, in the full mesh's orientation);
- ``tosca-legs-close``: ``tosca-5k`` with the operator built from
  ``horse10``, the pose whose legs come closest (2.5% of its 10-nearest
  neighbours are more than 4 mesh edges apart, against 1.5% in ``horse0``);
- ``articulated-close``: ``make_articulated`` with joints bent up to 90
  degrees (seed 2, resolution 7) and the operator built from ``pose-1``,
  in which legs, neck and tail touch or nearly touch the body (3.8% of its
  10-nearest neighbours are more than 4 mesh edges apart);
- ``tosca-holes``: ``tosca-5k`` with 8 holes cut into it (the triangles
  around 8 patches of 40 points each, the points of the patch removed), an
  open surface with nine boundary loops (the eight holes and a small one the
  remeshing leaves).

For each case: two training poses (the operator is built from the first),
100 components, ``mu = 0.01``, the other poses held out, the poses aligned
to the first training pose (Procrustes, weighted by the mesh's areas), and
errors the mean relative RMS error of the held-out poses weighted by the
mesh's vertex areas (:func:`skrpca.relative_rms_error`). The columns are the
hybrid basis with the operator of the mesh (:func:`cotangent_laplacian`),
of the cloud of the first training pose (:func:`knn_laplacian`, one pose),
of the cloud in both training poses (:func:`knn_laplacian` given the two
poses), and robust_laplacian's ``point_cloud_laplacian`` of the first
training pose; ratios are to the mesh's error.

Usage::

    python benchmarks/point_clouds.py
    python benchmarks/point_clouds.py --table spectrum
    python benchmarks/point_clouds.py --table hybrid --case tosca-holes
    python benchmarks/point_clouds.py --table crossing  # the edges across parts, with the mesh
    python benchmarks/point_clouds.py --table strays    # clouds with stray points added
"""

import argparse
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.sparse.linalg import eigsh

from skrpca import (
    Laplacian,
    RegularizedPCA,
    cotangent_laplacian,
    knn_laplacian,
    poses_to_samples,
    procrustes_align,
    relative_rms_error,
    samples_to_poses,
)
from skrpca.datasets import load_sumner_horse, load_tosca_horse, make_articulated

N_POINTS = 5000
N_COMPONENTS = 100
MU = 0.01
N_EIGENVALUES = 30


def edge_graph(vertices, faces):
    """The mesh's edges as a symmetric sparse matrix of their lengths."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    n = len(vertices)
    graph = sp.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    return graph.maximum(graph.T)


def farthest_points(graph, count, start=0):
    """``count`` vertices, each the farthest along the edges from those before it."""
    distance = dijkstra(graph, indices=[start])[0]
    chosen = [start]
    for _ in range(count - 1):
        j = int(np.argmax(distance))
        chosen.append(j)
        distance = np.minimum(distance, dijkstra(graph, indices=[j], limit=distance.max())[0])
    return np.array(chosen)


def remesh(vertices, faces, count):
    """A mesh on ``count`` farthest-point samples of the vertices of ``(vertices, faces)``.

    Every vertex is given to its nearest sample along the edges; a triangle
    whose three vertices belong to three samples gives the triangle of the
    samples (once, oriented as the original). Returns the samples' vertex
    indices and the new triangles over them.
    """
    graph = edge_graph(vertices, faces)
    samples = farthest_points(graph, count)
    _, _, source = dijkstra(graph, indices=samples, min_only=True, return_predecessors=True)
    position = np.empty(len(vertices), dtype=np.intp)
    position[samples] = np.arange(count)
    labels = position[source][faces]
    three = (
        (labels[:, 0] != labels[:, 1])
        & (labels[:, 1] != labels[:, 2])
        & (labels[:, 0] != labels[:, 2])
    )
    labels = labels[three]
    _, first = np.unique(np.sort(labels, axis=1), axis=0, return_index=True)
    return samples, labels[np.sort(first)]


def subsampled(data, count=N_POINTS):
    """The pose set ``data`` on ``count`` of its vertices, meshed again."""
    samples, faces = remesh(data.vertices[0], data.faces, count)
    return data.vertices[:, samples], faces


def cut_holes(vertices, faces, n_holes, size, seed=0):
    """Remove ``n_holes`` patches of ``size`` points (and their triangles).

    The patches are the ``size`` nearest points along the edges of ``n_holes``
    centres drawn at random (in the first pose). Returns the poses and faces
    on the remaining points.
    """
    graph = edge_graph(vertices[0], faces)
    centres = np.random.default_rng(seed).choice(len(vertices[0]), n_holes, replace=False)
    removed = np.zeros(len(vertices[0]), dtype=bool)
    for centre in centres:
        distance = dijkstra(graph, indices=[centre])[0]
        removed[np.argsort(distance)[:size]] = True
    keep = ~np.any(removed[faces], axis=1)
    used = np.unique(faces[keep])
    index = np.full(len(removed), -1)
    index[used] = np.arange(used.size)
    return vertices[:, used], index[faces[keep]]


def cases():
    """The benchmark's cases: name -> (poses, faces, training pose indices)."""
    tosca = load_tosca_horse()
    tosca_poses, tosca_faces = subsampled(tosca)
    sumner_poses, sumner_faces = subsampled(load_sumner_horse())
    names = list(tosca.names)
    articulated = make_articulated(n_poses=8, resolution=7, max_angle=90.0, random_state=2)
    holes = cut_holes(tosca_poses, tosca_faces, n_holes=8, size=40)
    return {
        "tosca-5k": (tosca_poses, tosca_faces, [0, 1]),
        "sumner-5k": (sumner_poses, sumner_faces, [0, 1]),
        "tosca-legs-close": (tosca_poses, tosca_faces,
                             [names.index("horse10"), names.index("horse0")]),
        "articulated-close": (articulated.vertices, articulated.faces, [1, 2]),
        "tosca-holes": (*holes, [0, 1]),
    }


def hybrid_error(laplacian, train, test, mass):
    """Mean relative RMS error of the ``test`` poses in the hybrid basis of ``train``."""
    model = RegularizedPCA(N_COMPONENTS, mu=MU, laplacian=laplacian).fit(poses_to_samples(train))
    X = poses_to_samples(test)
    reconstructed = samples_to_poses(model.inverse_transform(model.transform(X)))
    return float(np.mean(relative_rms_error(test, reconstructed, mass)))


def measure(poses, faces, train_idx):
    """The errors of one case: mesh, cloud (one pose), cloud (training poses), robust."""
    mesh = cotangent_laplacian((poses[train_idx[0]], faces))
    poses = procrustes_align(poses, train_idx[0], weights=mesh.mass)
    test_idx = [p for p in range(len(poses)) if p not in train_idx]
    train, test = poses[train_idx], poses[test_idx]
    operators = {
        "mesh": mesh,
        "knn (1 pose)": knn_laplacian(train[0]),
        "knn (2 poses)": knn_laplacian(train),
    }
    try:
        import robust_laplacian
    except ImportError:
        robust_laplacian = None
    if robust_laplacian is not None:
        operators["robust_laplacian"] = Laplacian(*robust_laplacian.point_cloud_laplacian(train[0]))
    return {name: hybrid_error(lap, train, test, mesh.mass) for name, lap in operators.items()}


def print_markdown(header, rows):
    """Print a table as markdown, after a blank line: the first column left-aligned."""
    print()
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


def spectrum(stiffness, mass, count=N_EIGENVALUES):
    """The first ``count`` nonzero eigenvalues of ``W v = lambda diag(mass) v``."""
    mass = sp.diags(np.asarray(mass.diagonal() if sp.issparse(mass) else mass))
    values = eigsh(sp.csc_matrix(stiffness), count + 1, M=sp.csc_matrix(mass), sigma=-1e-8,
                   which="LM")[0]
    return np.sort(values)[1:]


def grid_mesh(point, n_u, n_v, periodic_v):
    """A triangle mesh of ``point(u, v)`` over an ``n_u x n_v`` grid, periodic in ``u``.

    Without ``periodic_v`` the rows ``v = 0`` and ``v = n_v - 1`` are closed
    by a single pole vertex each (``point`` is asked for the poles at the
    ends of ``v``).
    """
    u = 2 * np.pi * np.arange(n_u) / n_u
    if periodic_v:
        v = 2 * np.pi * np.arange(n_v) / n_v
    else:
        v = np.pi * np.arange(1, n_v + 1) / (n_v + 1)
    U, V = np.meshgrid(u, v, indexing="ij")
    vertices = point(U.ravel(), V.ravel())
    index = np.arange(n_u * n_v).reshape(n_u, n_v)
    i0, i1 = index, np.roll(index, -1, axis=0)
    rows = n_v if periodic_v else n_v - 1
    j1 = np.roll(np.arange(n_v), -1)[:rows]
    a, b = i0[:, :rows], i1[:, :rows]
    c, d = i1[:, j1], i0[:, j1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    if not periodic_v:
        poles = point(np.zeros(2), np.array([0.0, np.pi]))
        south, north = len(vertices), len(vertices) + 1
        vertices = np.concatenate([vertices, poles])
        first, last = index[:, 0], index[:, -1]
        faces = np.concatenate([
            faces,
            np.stack([np.full(n_u, south), np.roll(first, -1), first], -1),
            np.stack([np.full(n_u, north), last, np.roll(last, -1)], -1),
        ])
    return vertices, faces


def thin_shapes():
    """The proxies for thin parts: name -> (fine mesh, number of cloud points)."""
    ring, tube = 2.0, 0.05
    torus = grid_mesh(lambda u, v: np.stack([(ring + tube * np.cos(v)) * np.cos(u),
                                             (ring + tube * np.cos(v)) * np.sin(u),
                                             tube * np.sin(v)], axis=-1), 800, 32, True)
    half = 0.015
    slab = grid_mesh(lambda u, v: np.stack([np.sin(v) * np.cos(u), np.sin(v) * np.sin(u),
                                            half * np.cos(v)], axis=-1), 400, 200, False)
    return {"thin torus": (torus, 3000), "closed slab": (slab, 4000)}


def spectrum_clouds():
    """The spectrum table's clouds: (name, points, reference mesh Laplacian)."""
    rng = np.random.default_rng(0)
    clouds = []
    for name, data in (("TOSCA horse", load_tosca_horse()), ("Sumner horse", load_sumner_horse())):
        V = data.vertices[0]
        mesh = cotangent_laplacian((V, data.faces))
        n = len(V)
        centered = V - V.mean(axis=0)
        along = centered @ np.linalg.svd(centered, full_matrices=False)[2][0]
        front = along >= np.median(along)
        back = np.flatnonzero(~front)
        subsets = {
            "all vertices": np.arange(n),
            "random 25%": np.sort(rng.choice(n, n // 4, replace=False)),
            "random 10%": np.sort(rng.choice(n, n // 10, replace=False)),
            "front half + 10% of the back": np.sort(np.concatenate(
                [np.flatnonzero(front), rng.choice(back, back.size // 10, replace=False)])),
        }
        clouds += [(f"{name}, {label}", V[idx], mesh) for label, idx in subsets.items()]
    for name, ((V, F), count) in thin_shapes().items():
        mesh = cotangent_laplacian((V, F))
        idx = rng.choice(len(V), count, replace=False, p=mesh.mass / mesh.mass.sum())
        clouds.append((name, V[np.sort(idx)], mesh))
    return clouds


def spectrum_table():
    """Print the spectrum table (markdown)."""
    try:
        import robust_laplacian
    except ImportError:
        robust_laplacian = None
    header = ["cloud", "points", "knn_laplacian %", "mass / area", "robust_laplacian %",
              "mass / area", "ratio", "<= 0.5x", "knn s", "robust s"]
    rows = []
    for name, P, mesh in spectrum_clouds():
        reference = spectrum(mesh.stiffness, mesh.mass)
        area = mesh.mass.sum()
        started = time.perf_counter()
        lap = knn_laplacian(P)
        ours_time = time.perf_counter() - started
        ours = np.mean(np.abs(spectrum(lap.stiffness, lap.mass) - reference) / reference)
        row = [name, f"{len(P):,}", f"{100 * ours:.1f}", f"{lap.mass.sum() / area:.3f}"]
        if robust_laplacian is not None:
            started = time.perf_counter()
            W, M = robust_laplacian.point_cloud_laplacian(P)
            theirs_time = time.perf_counter() - started
            theirs = np.mean(np.abs(spectrum(W, M) - reference) / reference)
            row += [f"{100 * theirs:.1f}", f"{M.diagonal().sum() / area:.3f}",
                    f"{ours / theirs:.2f}x", "yes" if ours <= 0.5 * theirs else "no",
                    f"{ours_time:.2f}", f"{theirs_time:.2f}"]
        else:
            row += ["", "", "", "", f"{ours_time:.2f}", ""]
        rows.append(row)
        print(" | ".join(row), flush=True)
    print_markdown(header, rows)


def crossing_table(ratios=(2.0, 3.0, 5.0)):
    """Print, for the horses' clouds, what the edges across parts cost (markdown).

    An edge of ``knn_laplacian`` counts as across parts where its ends are
    more than ``ratio`` times farther apart along the horse's mesh (Dijkstra
    over its edges) than in space. For each ratio: how many edges that is,
    their share of the total weight, and the spectrum error without them
    (their weights removed; the first 30 eigenvalues past those of the pieces
    they leave apart, a few points at most, compared).
    """
    header = ["cloud", "edges", "knn_laplacian %"] + [
        f"{label} past {r:g}x" for r in ratios for label in ("edges", "weight", "error %")]
    rows = []
    for name, P, mesh in spectrum_clouds():
        if "horse" not in name:
            continue
        data = load_tosca_horse() if name.startswith("TOSCA") else load_sumner_horse()
        vertices = data.vertices[0]
        # The cloud's points are vertices of pose 0: their indices in the mesh.
        index = {tuple(v): i for i, v in enumerate(vertices)}
        where = np.array([index[tuple(p)] for p in P])
        graph = edge_graph(vertices, data.faces)
        lap = knn_laplacian(P)
        upper = sp.triu(lap.stiffness, 1).tocoo()
        space = np.linalg.norm(P[upper.row] - P[upper.col], axis=1)
        along = np.full(upper.nnz, np.inf)
        for start in range(0, len(P), 2000):
            rows_here = (upper.row >= start) & (upper.row < start + 2000)
            D = dijkstra(graph, indices=where[start:start + 2000],
                         limit=max(ratios) * 2 * space.max())
            along[rows_here] = D[upper.row[rows_here] - start, where[upper.col[rows_here]]]
        reference = spectrum(mesh.stiffness, mesh.mass)
        ours = np.mean(np.abs(spectrum(lap.stiffness, lap.mass) - reference) / reference)
        row = [name, f"{upper.nnz:,}", f"{100 * ours:.1f}"]
        for ratio in ratios:
            across = along > ratio * space
            kept = sp.coo_matrix((upper.data[~across], (upper.row[~across], upper.col[~across])),
                                 shape=upper.shape)
            kept = kept + kept.T
            stiffness = kept - sp.diags(np.asarray(kept.sum(axis=1)).ravel())
            values = np.sort(eigsh(sp.csc_matrix(stiffness), N_EIGENVALUES + 20,
                                   M=sp.diags(lap.mass).tocsc(), sigma=-1e-8, which="LM")[0])
            values = values[values > 1e-8 * values[-1]][:N_EIGENVALUES]
            error = np.mean(np.abs(values - reference) / reference)
            row += [f"{across.sum():,}", f"{upper.data[across].sum() / upper.data.sum():.3f}",
                    f"{100 * error:.1f}"]
        rows.append(row)
        print(" | ".join(row), flush=True)
    print_markdown(header, rows)


def strays_table(counts=(0, 10, 30)):
    """Print the spectrum of clouds with stray points added (markdown).

    The strays are drawn uniformly in the cloud's bounding box enlarged 1.5
    times, keeping those farther from every point than 5 times the cloud's
    median nearest-neighbour distance; the reference is the spectrum of the
    clean cloud's surface (the unit sphere's ``l (l + 1)``, the horse's mesh).
    ``below`` counts the eigenvalues under half the reference's first.
    """
    import warnings

    from scipy.spatial import cKDTree
    try:
        import robust_laplacian
    except ImportError:
        robust_laplacian = None
    rng = np.random.default_rng(0)
    sphere = rng.standard_normal((3000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    degrees = np.arange(1, 7)
    sphere_reference = np.repeat(degrees * (degrees + 1.0), 2 * degrees + 1)[:N_EIGENVALUES]
    horse = load_tosca_horse()
    mesh = cotangent_laplacian((horse.vertices[0], horse.faces))
    subset = horse.vertices[0][np.sort(rng.choice(mesh.n_vertices, mesh.n_vertices // 10,
                                                  replace=False))]
    clouds = [("unit sphere", sphere, sphere_reference),
              ("TOSCA horse, random 10%", subset, spectrum(mesh.stiffness, mesh.mass))]
    header = ["cloud", "strays", "knn_laplacian %", "below", "robust_laplacian %", "below"]
    rows = []
    for name, P, reference in clouds:
        tree = cKDTree(P)
        spacing = np.median(tree.query(P, 2)[0][:, 1])
        low, high = P.min(axis=0), P.max(axis=0)
        middle, half = (low + high) / 2, 0.75 * (high - low)
        for count in counts:
            strays = np.zeros((0, 3))
            while len(strays) < count:
                draw = rng.uniform(middle - half, middle + half, (4 * count, 3))
                strays = np.vstack([strays, draw[tree.query(draw)[0] > 5 * spacing]])
            cloud = np.vstack([P, strays[:count]])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                lap = knn_laplacian(cloud)
            ours = spectrum(lap.stiffness, lap.mass)
            row = [name, str(count), f"{100 * np.mean(np.abs(ours - reference) / reference):.1f}",
                   str(int(np.sum(ours < 0.5 * reference[0])))]
            if robust_laplacian is not None:
                theirs = spectrum(*robust_laplacian.point_cloud_laplacian(cloud))
                row += [f"{100 * np.mean(np.abs(theirs - reference) / reference):.1f}",
                        str(int(np.sum(theirs < 0.5 * reference[0])))]
            rows.append(row)
            print(" | ".join(row), flush=True)
    print_markdown(header, rows)


def hybrid_table(chosen):
    """Print the hybrid table (markdown) for the cases ``chosen`` (all if None)."""
    all_cases = cases()
    chosen = chosen or list(all_cases)
    header = ["case", "points", "mesh %", "knn 1 pose %", "ratio", "knn 2 poses %", "ratio",
              "robust_laplacian %", "ratio"]
    rows = []
    for name in chosen:
        poses, faces, train_idx = all_cases[name]
        errors = measure(poses, faces, train_idx)
        row = [name, f"{poses.shape[1]:,}", f"{100 * errors['mesh']:.3f}"]
        for key in ("knn (1 pose)", "knn (2 poses)", "robust_laplacian"):
            if key in errors:
                row += [f"{100 * errors[key]:.3f}", f"{errors[key] / errors['mesh']:.2f}x"]
        rows.append(row)
        print(" | ".join(row), flush=True)
    print_markdown(header, rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", choices=["spectrum", "hybrid", "both", "crossing", "strays"],
                        default="both",
                        help="which table to print (default: both; crossing: what the "
                             "edges across parts of the horses cost; strays: clouds with "
                             "stray points added)")
    parser.add_argument("--case", action="append",
                        help="hybrid table: run only this case (repeatable)")
    args = parser.parse_args()
    started = time.perf_counter()
    if args.table in ("spectrum", "both"):
        spectrum_table()
        print()
    if args.table in ("hybrid", "both"):
        hybrid_table(args.case)
    if args.table == "crossing":
        crossing_table()
    if args.table == "strays":
        strays_table()
    print(f"\n{time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
