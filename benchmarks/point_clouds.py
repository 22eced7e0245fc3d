"""Point clouds of real shapes: the hybrid basis from a point cloud against a mesh's.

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
    python benchmarks/point_clouds.py --case tosca-holes
"""

import argparse
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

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


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", help="run only this case (repeatable)")
    args = parser.parse_args()
    started = time.perf_counter()
    all_cases = cases()
    chosen = args.case or list(all_cases)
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
    print()
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print(f"\n{time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
