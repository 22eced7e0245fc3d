"""The paper's experiment: poses outside the training set, in three bases.

Train on a few poses of one shape, then represent the other poses with the
same number of basis functions of (a) the Laplace-Beltrami eigenbasis of the
first training pose, (b) PCA of the training poses, and (c) the regularized
(hybrid) basis, with ``mu`` chosen by leave-one-pose-out cross-validation on
the training poses only. ``python -m skrpca demo`` runs it.
"""

import csv
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sklearn.model_selection import LeaveOneGroupOut
from sklearn.utils import Bunch

from ._io import write_mesh
from ._shapes import (
    patch_around,
    pose_groups,
    poses_to_samples,
    procrustes_align,
    read_meshes,
    relative_rms_error,
    samples_to_poses,
)

__all__ = ["run_demo", "DemoResult", "DEFAULT_MU_GRID"]

#: The values of ``mu`` tried by cross-validation (and drawn in the curve).
DEFAULT_MU_GRID = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)

DATASETS = ("auto", "tosca", "sumner", "synthetic")
METHODS = ("LBO", "PCA", "hybrid")

# Page axes (right, up) for drawing each data set from the side.
_VIEWS = {
    "tosca": ((0, 1, 0), (0, 0, 1)),
    "sumner": ((0, 0, 1), (0, 1, 0)),
    "synthetic": ((1, 0, 0), (0, 0, 1)),
}
_MAX_SHOWN = 6  # test poses drawn in the reconstruction figure


@dataclass
class DemoResult:
    """What :func:`run_demo` measured.

    Attributes
    ----------
    title : str
        The data set.
    train_names, test_names : list of str
        The poses trained on and the poses represented.
    n_components : int
        Basis size of the LBO and hybrid bases (PCA has at most ``3 *
        len(train_names)`` components).
    mu_grid : ndarray
        The values of ``mu`` tried.
    cv_errors : ndarray of shape (len(mu_grid),)
        Mean relative RMS error of the held-out training pose, per ``mu``.
    mu : float
        The ``mu`` chosen by cross-validation (smallest ``cv_errors``).
    test_curve : ndarray of shape (len(mu_grid),)
        Mean error of the test poses per ``mu`` (shown, never used to choose).
    errors : dict of str to ndarray
        Per test pose error of ``"LBO"``, ``"PCA"`` and ``"hybrid"`` (at ``mu``),
        as fractions of the bounding-box diagonal.
    completion : dict of str to ndarray
        Per test pose error, on a hidden patch of 15% of its vertices, of the
        completion (:meth:`~skrpca.RegularizedPCA.complete`, its truncated
        model ``covariance="truncated"``) by the LBO model
        (``mu = 1e4``), PCA and the hybrid (at ``mu``), as fractions of the
        bounding-box diagonal.
    timings : dict of str to float
        Seconds spent in each stage.
    files : list of pathlib.Path
        The files written.
    """

    title: str
    train_names: list
    test_names: list
    n_components: int
    mu_grid: np.ndarray
    cv_errors: np.ndarray
    mu: float
    test_curve: np.ndarray
    errors: dict
    completion: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    files: list = field(default_factory=list)

    def mean_errors(self):
        """Mean error over the test poses of each method, as a dict."""
        return {method: float(np.mean(values)) for method, values in self.errors.items()}

    def table(self):
        """The per-pose error table, in percent of the bounding-box diagonal, as text."""
        means = self.mean_errors()
        return _pose_table(self.test_names, self.errors, 3) + (
            f"\nhybrid / LBO = {means['hybrid'] / means['LBO']:.2f}, "
            f"hybrid / PCA = {means['hybrid'] / means['PCA']:.3f} "
            f"(mu = {self.mu:g}, chosen by leave-one-pose-out CV on the training poses)"
        )

    def completion_table(self):
        """The per-pose completion error table, in percent of the diagonal, as text."""
        return _pose_table(self.test_names, self.completion, 2)


def _pose_table(names, errors, digits):
    """Rows of per-pose errors (fractions) of each method in percent, and their mean."""
    width = max(8, *(len(name) for name in names))
    lines = [f"{'pose':<{width}}" + "".join(f"{method:>9}" for method in METHODS)]
    rows = [(name, [errors[m][i] for m in METHODS]) for i, name in enumerate(names)]
    rows.append(("mean", [np.mean(errors[m]) for m in METHODS]))
    for name, values in rows:
        lines.append(f"{name:<{width}}" + "".join(f"{100 * v:>8.{digits}f}%" for v in values))
    return "\n".join(lines)


def _print(verbose, message):
    if verbose:
        print(message, flush=True)


def _pose_set(dataset):
    """The pose set named ``dataset`` (or given as a Bunch), with a title and a view."""
    from .datasets import _loaders, load_sumner_horse, load_tosca_horse, make_articulated

    if isinstance(dataset, (Bunch, dict)):
        data = Bunch(**dataset)
        for key in ("vertices", "faces"):
            if key not in data:
                raise ValueError(f"a pose set given as a Bunch needs {key!r}.")
        n_poses = np.shape(data["vertices"])[0]
        data.setdefault("names", np.array([f"pose-{p}" for p in range(n_poses)]))
        data.setdefault("title", "pose set")
        data.setdefault("view", None)
        data.setdefault("default_test", None)
        return data
    if dataset not in DATASETS:
        raise ValueError(f"dataset must be one of {', '.join(DATASETS)}, got {dataset!r}.")
    if dataset == "auto":
        dataset = "tosca" if _loaders._is_available("tosca") else "synthetic"
    if dataset == "tosca":
        data, title, test = load_tosca_horse(), "TOSCA horse", None
    elif dataset == "sumner":
        data, title = load_sumner_horse(), "Sumner horse"
        test = [name for name in data.names if name.startswith("gallop")]
    else:
        data = make_articulated(n_poses=8, resolution=6, random_state=0)
        title, test = "synthetic articulated shape (make_articulated, seed 0)", None
    return Bunch(
        vertices=data.vertices, faces=data.faces, names=data.names,
        title=title, view=_VIEWS[dataset], default_test=test,
    )


# The files the demo writes in its output folder, beside meshes/*.ply.
_OUTPUT_FILES = ("errors.csv", "reconstructions.png", "reconstruction.png",
                 "error_vs_mu.png")


def _check_output(folder):
    """Refuse, before any work, an output folder that cannot be made or written to."""
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"the output {str(folder)!r} is a file; give a folder (made if it "
                         "does not exist).")
    existing = folder
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"the output {str(folder)!r} cannot be made: {str(existing)!r} is a "
                         "file, not a folder.")
    # A file made and removed, where the permissions alone can say yes and a write fail
    # (a read-only mount, /proc as root).
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise ValueError(f"the output {str(folder)!r} cannot be written: {str(existing)!r} is "
                         f"not writable ({exc.strerror}).") from None
    meshes = folder / "meshes"
    if meshes.exists() and not meshes.is_dir():
        raise ValueError(f"the output {str(folder)!r} holds a file {str(meshes)!r} where the "
                         "demo writes its folder of meshes; move it or give another output.")
    for name in _OUTPUT_FILES:
        if (folder / name).is_dir():
            raise ValueError(f"the output {str(folder)!r} holds a folder {name!r} where the "
                             "demo writes a file of that name; move it or give another "
                             "output.")


def _written_before(folder):
    """The files of the kinds the demo writes that ``folder`` already holds."""
    if not folder.is_dir():
        return set()
    candidates = [folder / name for name in _OUTPUT_FILES]
    candidates += (folder / "meshes").glob("*.ply") if (folder / "meshes").is_dir() else []
    return {path for path in candidates if path.is_file()}


def _resolve(tokens, names, what):
    """Pose indices from names or integer positions."""
    lookup = {str(name): i for i, name in enumerate(names)}
    indices = []
    for token in tokens:
        token = str(token)
        if token in lookup:
            indices.append(lookup[token])
        elif token.lstrip("-").isdigit() and -len(names) <= int(token) < len(names):
            indices.append(int(token) % len(names))
        else:
            shown = ", ".join(list(lookup)[:12]) + (", ..." if len(lookup) > 12 else "")
            raise ValueError(f"unknown {what} pose {token!r}; the poses are: {shown}.")
    if len(set(indices)) != len(indices):
        raise ValueError(f"the {what} poses repeat a pose: {list(tokens)}.")
    return indices


def _pose_error(estimator, X):
    """Minus the mean relative RMS error of the poses in ``X`` (rows x, y, z of each)."""
    poses = samples_to_poses(X)
    reconstructed = samples_to_poses(_reconstruct(estimator, X))
    return -float(np.mean(relative_rms_error(poses, reconstructed,
                                             estimator.laplacian_.mass)))


def _completion_error(model, pose, mask, mass):
    """Area-weighted RMS error of the completed ``pose`` on its hidden ``mask``, relative
    to the diagonal of its bounding box."""
    partial = pose.copy()
    partial[mask] = np.nan
    X = poses_to_samples(partial[np.newaxis], allow_missing=True)
    completed = samples_to_poses(model.complete(X, covariance="truncated"))[0]
    squared = np.sum((completed[mask] - pose[mask]) ** 2, axis=1)
    return np.sqrt(squared @ mass[mask] / mass[mask].sum()) / np.linalg.norm(np.ptp(pose, axis=0))


def _project(components, mass, X):
    """``A``-orthogonal projection of the rows of ``X`` onto the span of ``components``."""
    return (X @ (mass[:, None] * components.T)) @ components


def _reconstruct(estimator, X):
    return estimator.inverse_transform(estimator.transform(X))


def _default_view(vertices):
    """Page axes for unknown data: the two main axes of the first pose."""
    centred = vertices - vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return vt[0], vt[1]


def run_demo(
    dataset="auto",
    *,
    meshes=None,
    train=None,
    test=None,
    n_components=100,
    mu_grid=None,
    align=False,
    output="skrpca-demo",
    figures=True,
    verbose=True,
):
    """Run the paper's experiment and write its table and figures.

    Train on a few poses, then represent the other poses with
    ``n_components`` basis functions of (a) the Laplace-Beltrami (LBO)
    eigenbasis of the first training pose, (b) PCA of the training poses and
    (c) :class:`~skrpca.RegularizedPCA`, whose ``mu`` is chosen by
    leave-one-pose-out cross-validation on the training poses only. The error
    of a pose is its area-weighted RMS distance to its projection, relative
    to the diagonal of its bounding box (:func:`~skrpca.relative_rms_error`).

    The coordinate functions are not centred (``center=False``), as in the
    paper: the rows of ``X`` are the ``x``, ``y`` and ``z`` of each pose, so
    a mean over rows would average ``x`` with ``y`` and ``z``; the constant
    function kept in the basis represents each pose's translation instead.

    Parameters
    ----------
    dataset : {"auto", "tosca", "sumner", "synthetic"} or Bunch, default="auto"
        The pose set. ``"auto"`` is the TOSCA horse when its data file is
        installed, else the synthetic shape of
        :func:`~skrpca.datasets.make_articulated` (8 poses, seed 0). A Bunch
        (or dict) with ``vertices`` and ``faces`` (and optionally ``names``)
        is used as given. Ignored when ``meshes`` is given.
    meshes : sequence of path-like, default=None
        Mesh files of one shape in several poses with one connectivity (see
        :func:`~skrpca.read_meshes`).
    train : sequence of str or int, default=None
        Names or indices of the training poses; the first two poses if
        ``None``. The Laplacian is that of the first one.
    test : sequence of str or int, default=None
        The poses to represent; if ``None``, all others (the gallop frames for
        the Sumner horse).
    n_components : int, default=100
        Size of the LBO and hybrid bases. PCA of ``k`` poses has at most
        ``3 k`` components, and uses that many.
    mu_grid : sequence of float, default=None
        Values of ``mu`` for cross-validation; ``DEFAULT_MU_GRID``
        (``1e-3`` to ``100``, one per decade) if ``None``.
    align : bool, default=False
        Rigidly align every pose to the first training pose first
        (:func:`~skrpca.procrustes_align`, weighted by its vertex areas).
    output : path-like or None, default="skrpca-demo"
        Folder for ``errors.csv``, the figures, and ``meshes/``: each test
        pose's reconstruction by each method as a PLY mesh with the error per
        vertex (a scalar property ``error``); ``None`` writes nothing. It is
        made if missing, and checked before any work; files in it from an
        earlier run that this one does not write are counted in a message.
    figures : bool, default=True
        Draw the PNG figures (needs matplotlib; skipped with a message
        when it is not installed).
    verbose : bool, default=True
        Print progress and the table.

    Returns
    -------
    result : DemoResult
        The errors, the chosen ``mu``, the curves, timings and files.

    Examples
    --------
    >>> from skrpca.datasets import make_articulated
    >>> from skrpca._demo import run_demo
    >>> shape = make_articulated(n_poses=4, resolution=3, random_state=0)
    >>> result = run_demo(shape, n_components=20, mu_grid=[0.01, 1.0], output=None,
    ...                   verbose=False)
    >>> result.test_names
    ['pose-2', 'pose-3']
    >>> sorted(result.errors)
    ['LBO', 'PCA', 'hybrid']
    """
    from . import RegularizedPCA, RegularizedPCACV, cotangent_laplacian
    from ._validation import check_int

    started = time.perf_counter()
    timings = {}
    n_components = check_int(n_components, "n_components", minimum=1)
    mu_grid = np.array(DEFAULT_MU_GRID if mu_grid is None else mu_grid, dtype=np.float64)
    if mu_grid.ndim != 1 or mu_grid.size == 0 or not np.all(np.isfinite(mu_grid)) or np.any(
        mu_grid <= 0
    ):
        raise ValueError(f"mu_grid must be a non-empty list of positive numbers, got {mu_grid}.")
    mu_grid = np.unique(mu_grid)
    earlier = set()
    if output is not None:
        _check_output(Path(output))
        earlier = _written_before(Path(output))

    data = _pose_set(dataset) if meshes is None else Bunch(
        **read_meshes(meshes), title="your meshes", view=None, default_test=None
    )
    names = [str(name) for name in data.names]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(
            f"poses are named by their file names, and {repeated} name more than one "
            "file: rename the files so that each has a name of its own (the outputs are "
            "written under these names).")
    vertices = np.asarray(data.vertices, dtype=np.float64)
    if vertices.ndim != 3 or len(names) != len(vertices):
        raise ValueError(
            f"vertices of shape {vertices.shape} must be (n_poses, n_vertices, 3) with one "
            f"name per pose; got {len(names)} names."
        )
    if len(names) < 3:
        raise ValueError(
            f"the demo needs at least three poses (two to train on, one to test), got "
            f"{len(names)}."
        )
    if not len(np.asarray(data.faces).reshape(-1, 3)):
        raise ValueError(
            "the demo needs triangle meshes, and these poses have no faces (point clouds): "
            "build their operator in Python with knn_laplacian(vertices) and fit "
            "RegularizedPCA(laplacian=...) on it.")
    # The default is the first two poses given, whatever their names (files named "1",
    # "2", ... would otherwise be taken by name).
    train_idx = [0, 1] if train is None else _resolve(train, names, "training")
    if len(train_idx) < 2:
        raise ValueError(
            "cross-validation by pose needs at least two training poses, got "
            f"{len(train_idx)}."
        )
    if test is None and data.default_test is not None:
        # The set's own test poses, less those chosen for training.
        test_idx = [i for i in _resolve(data.default_test, names, "test")
                    if i not in train_idx]
    elif test is None:
        test_idx = [i for i in range(len(names)) if i not in train_idx]
    else:
        test_idx = _resolve(test, names, "test")
    if not test_idx:
        if test is None and data.default_test is not None:
            raise ValueError(
                "no test poses: the pose set's own test poses are all training poses; "
                "name test poses with test= (--test).")
        raise ValueError("no test poses: every pose is a training pose.")
    overlap = sorted(set(train_idx) & set(test_idx))
    if overlap:
        raise ValueError(
            f"poses {[names[i] for i in overlap]} are both training and test poses."
        )
    n_vertices = vertices.shape[1]
    if n_components >= n_vertices:
        raise ValueError(
            f"n_components={n_components} must be smaller than the number of vertices "
            f"({n_vertices})."
        )
    train_names = [names[i] for i in train_idx]
    test_names = [names[i] for i in test_idx]
    _print(verbose, f"{data.title}: {len(names)} poses x {n_vertices} vertices, "
                    f"{len(data.faces)} triangles")
    _print(verbose, f"train on {', '.join(train_names)}; test on {len(test_names)} poses; "
                    f"{n_components} components")

    tic = time.perf_counter()
    laplacian = cotangent_laplacian((vertices[train_idx[0]], data.faces))
    mass = laplacian.mass
    if align:
        vertices = procrustes_align(vertices, train_idx[0], weights=mass)
    timings["laplacian"] = time.perf_counter() - tic
    _print(verbose, f"[1/4] cotangent Laplacian of {train_names[0]}: "
                    f"{timings['laplacian']:.1f} s")

    train_poses, test_poses = vertices[train_idx], vertices[test_idx]
    X_train, X_test = poses_to_samples(train_poses), poses_to_samples(test_poses)

    def errors_of(reconstructed):
        return relative_rms_error(test_poses, samples_to_poses(reconstructed), mass)

    # (a) and (b): the two baselines.
    tic = time.perf_counter()
    lbo = laplacian.eigenbasis(n_components)[1].T
    errors = {"LBO": errors_of(_project(lbo, mass, X_test))}
    n_pca = min(n_components, X_train.shape[0])
    pca = RegularizedPCA(n_pca, mu=0.0, laplacian=laplacian, center=False).fit(X_train)
    errors["PCA"] = errors_of(_reconstruct(pca, X_test))
    timings["baselines"] = time.perf_counter() - tic
    _print(verbose, f"[2/4] LBO basis ({n_components} eigenfunctions) and PCA "
                    f"({n_pca} components): {timings['baselines']:.1f} s")

    # (c): mu by leave-one-pose-out cross-validation on the training poses.
    tic = time.perf_counter()
    groups = pose_groups(len(train_idx))
    _print(verbose, f"[3/4] choosing mu: leave-one-pose-out CV, {len(train_idx)} folds x "
                    f"{len(mu_grid)} values")
    search = RegularizedPCACV((n_components,), tuple(mu_grid), laplacian=laplacian,
                              center=False, cv=LeaveOneGroupOut(), scoring=_pose_error,
                              refit=False, random_state=0)
    search.fit(X_train, groups=groups)
    cv_errors = -search.cv_results_["mean_test_score"]
    for value, error in zip(mu_grid, cv_errors):
        _print(verbose, f"      mu = {value:<8g} CV error {100 * error:.3f}%")
    chosen = int(search.best_index_)
    mu = float(search.mu_)
    timings["cross-validation"] = time.perf_counter() - tic
    _print(verbose, f"      chosen mu = {mu:g} ({timings['cross-validation']:.1f} s, "
                    f"{search.solver_})")

    # The hybrid on all training poses, for every mu (the curve), kept at the chosen one.
    tic = time.perf_counter()
    _print(verbose, "[4/4] hybrid basis on the training poses, error of the test poses per mu")
    test_curve = np.empty(len(mu_grid))
    reconstructions = {}
    for k, value in enumerate(mu_grid):
        model = RegularizedPCA(n_components, mu=value, laplacian=laplacian, center=False)
        reconstructed = _reconstruct(model.fit(X_train), X_test)
        per_pose = errors_of(reconstructed)
        test_curve[k] = per_pose.mean()
        if k == chosen:
            errors["hybrid"] = per_pose
            reconstructions["hybrid"] = reconstructed
            hybrid = model
        _print(verbose, f"      mu = {value:<8g} test error {100 * test_curve[k]:.3f}%")
    timings["hybrid"] = time.perf_counter() - tic
    _print(verbose, f"      ({timings['hybrid']:.1f} s)")

    # Completion: each test pose with a patch of 15% of its vertices hidden.
    tic = time.perf_counter()
    lbo_model = RegularizedPCA(n_components, mu=1e4, laplacian=laplacian, center=False,
                               random_state=0).fit(X_train)
    centers = np.random.default_rng(0).integers(0, n_vertices, size=len(test_idx))
    completion = {method: np.array([
        _completion_error(model, pose, patch_around(pose, center), mass)
        for pose, center in zip(test_poses, centers)])
        for method, model in zip(METHODS, (lbo_model, pca, hybrid))}
    timings["completion"] = time.perf_counter() - tic

    result = DemoResult(
        title=data.title, train_names=train_names, test_names=test_names,
        n_components=n_components, mu_grid=mu_grid, cv_errors=cv_errors, mu=mu,
        test_curve=test_curve, errors=errors, completion=completion, timings=timings,
    )
    _print(verbose, "\nrelative RMS error (percent of the bounding-box diagonal):")
    _print(verbose, result.table())
    _print(verbose, "\ncompletion of a hidden patch of 15% of the vertices (error on the "
                    "patch, percent of the diagonal;\nLBO model: mu = 1e4):")
    _print(verbose, result.completion_table())

    if output is not None:
        folder = Path(output)
        folder.mkdir(parents=True, exist_ok=True)
        result.files.append(_write_csv(result, folder / "errors.csv"))
        reconstructed = {"LBO": _project(lbo, mass, X_test), "PCA": _reconstruct(pca, X_test),
                         "hybrid": reconstructions["hybrid"]}
        result.files += _write_meshes(folder / "meshes", test_names, test_poses, data.faces,
                                      reconstructed)
        if figures:
            tic = time.perf_counter()
            try:
                from ._plotting import _require_matplotlib

                _require_matplotlib()
            except ImportError as exc:
                _print(verbose, f"figures skipped: {exc}")
            else:
                shown = {m: samples_to_poses(r) for m, r in reconstructed.items()}
                view = data.view or _default_view(vertices[train_idx[0]])
                result.files += _draw(result, train_poses, test_poses, shown, data.faces, view,
                                      folder)
                timings["figures"] = time.perf_counter() - tic
                _print(verbose, f"figures: {timings['figures']:.1f} s")
        meshes = [path for path in result.files if path.suffix == ".ply"]
        others = [str(path) for path in result.files if path.suffix != ".ply"]
        _print(verbose, "wrote " + ", ".join(others) + f" and {len(meshes)} meshes (PLY, "
                        f"with the error per vertex) in {folder / 'meshes'}")
        stale = sorted(earlier - {Path(path) for path in result.files})
        if stale:
            _print(verbose, f"{len(stale)} files of the demo's in {folder} are from an "
                            f"earlier run and were not written by this one (the first: "
                            f"{stale[0]})")
    timings["total"] = time.perf_counter() - started
    _print(verbose, f"done in {timings['total']:.1f} s")
    return result


def _write_meshes(folder, names, poses, faces, reconstructed):
    """Each test pose's reconstruction by each method, as PLY with the per-vertex error."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for method, X in reconstructed.items():
        for name, pose, approx in zip(names, poses, samples_to_poses(X)):
            error = np.linalg.norm(approx - pose, axis=1) / np.linalg.norm(np.ptp(pose, axis=0))
            paths.append(write_mesh(folder / f"{name}-{method}.ply", approx, faces, error,
                                    name="error"))
    return paths


def _write_csv(result, path):
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["pose"] + [f"{method} error" for method in METHODS])
        for i, name in enumerate(result.test_names):
            writer.writerow([name] + [f"{result.errors[m][i]:.6g}" for m in METHODS])
        means = result.mean_errors()
        writer.writerow(["mean"] + [f"{means[m]:.6g}" for m in METHODS])
    return path


def _same_limits(axes):
    """Give the drawn panels one scale: the union of their limits."""
    drawn = [ax for ax in axes if ax.collections]
    xs = np.array([ax.get_xlim() for ax in drawn])
    ys = np.array([ax.get_ylim() for ax in drawn])
    for ax in drawn:
        ax.set_xlim(xs[:, 0].min(), xs[:, 1].max())
        ax.set_ylim(ys[:, 0].min(), ys[:, 1].max())


def _draw(result, train_poses, test_poses, shown, faces, view, folder):
    """The reconstruction figures and the error-vs-mu curve; returns their paths."""
    # Figures are drawn without pyplot, so the user's backend is left alone.
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    from ._plotting import plot_mesh

    diagonals = np.linalg.norm(test_poses.max(axis=1) - test_poses.min(axis=1), axis=1)
    vertex_errors = {
        method: 100 * np.linalg.norm(shown[method] - test_poses, axis=2) / diagonals[:, None]
        for method in METHODS
    }
    # One colour scale for all panels; PCA, off the training poses, saturates it.
    vmax = float(np.percentile(np.concatenate(
        [vertex_errors["LBO"].ravel(), vertex_errors["hybrid"].ravel()]
    ), 99))
    norm = Normalize(0.0, vmax)
    cmap = "viridis"
    labels = {
        "LBO": f"LBO basis ({result.n_components})",
        "PCA": "PCA of the training poses",
        "hybrid": f"hybrid, mu = {result.mu:g}",
    }
    means = result.mean_errors()
    files = []

    # Figure 4 of the paper: training poses, test poses, and their projections.
    n_test = len(result.test_names)
    picks = np.unique(np.linspace(0, n_test - 1, min(n_test, _MAX_SHOWN)).round().astype(int))
    columns = max(len(picks), len(train_poses))
    fig = Figure(figsize=(2.4 * columns, 11))
    axes = fig.subplots(5, columns, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for j, pose in enumerate(train_poses):
        plot_mesh(pose, faces, ax=axes[0, j], view=view)
        axes[0, j].set_title(f"train: {result.train_names[j]}", fontsize=9)
    for j, i in enumerate(picks):
        plot_mesh(test_poses[i], faces, ax=axes[1, j], view=view)
        axes[1, j].set_title(f"test: {result.test_names[i]}", fontsize=9)
        for row, method in enumerate(METHODS, start=2):
            plot_mesh(shown[method][i], faces, vertex_errors[method][i], ax=axes[row, j],
                      view=view, cmap=cmap, vmin=0.0, vmax=vmax)
            axes[row, j].set_title(f"{100 * result.errors[method][i]:.2f}%", fontsize=9)
    for row, method in enumerate(METHODS, start=2):
        axes[row, 0].text(-0.05, 0.5, f"{labels[method]}\nmean {100 * means[method]:.2f}%",
                          transform=axes[row, 0].transAxes, ha="right", va="center",
                          fontsize=9)
    _same_limits(axes.ravel())
    fig.suptitle(f"{result.title}: projections of the test poses "
                 "(colour: distance to the true pose)")
    fig.subplots_adjust(left=0.13, right=0.9, top=0.93, bottom=0.02, wspace=0.05, hspace=0.15)
    fig.colorbar(ScalarMappable(norm, cmap), cax=fig.add_axes([0.92, 0.08, 0.012, 0.5]),
                 label="% of bounding-box diagonal")
    files.append(folder / "reconstructions.png")
    fig.savefig(files[-1], dpi=90)

    # Figure 1 of the paper: one test pose in the three bases, side by side.
    i = int(picks[0])
    fig = Figure(figsize=(13, 3.8))
    axes = fig.subplots(1, 4)
    plot_mesh(test_poses[i], faces, ax=axes[0], view=view)
    axes[0].set_title(f"{result.test_names[i]}\n(true pose)", fontsize=10)
    for ax, method in zip(axes[1:], ("PCA", "LBO", "hybrid")):
        plot_mesh(shown[method][i], faces, vertex_errors[method][i], ax=ax, view=view,
                  cmap=cmap, vmin=0.0, vmax=vmax)
        ax.set_title(f"{labels[method]}\nerror {100 * result.errors[method][i]:.2f}%",
                     fontsize=10)
    _same_limits(axes)
    fig.subplots_adjust(left=0.01, right=0.9, top=0.85, bottom=0.02, wspace=0.02)
    fig.colorbar(ScalarMappable(norm, cmap), cax=fig.add_axes([0.92, 0.1, 0.012, 0.7]),
                 label="% of bounding-box diagonal")
    files.append(folder / "reconstruction.png")
    fig.savefig(files[-1], dpi=90)

    # The error against mu.
    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
    ax.semilogx(result.mu_grid, 100 * result.test_curve, "o-", label="hybrid, test poses")
    ax.semilogx(result.mu_grid, 100 * result.cv_errors, "s--",
                label="hybrid, held-out training pose (CV)")
    ax.axhline(100 * means["LBO"], color="tab:green", ls=":", label="LBO basis, test poses")
    ax.axhline(100 * means["PCA"], color="tab:red", ls=":", label="PCA, test poses")
    ax.axvline(result.mu, color="0.5", lw=0.8)
    ax.annotate(f"CV choice mu = {result.mu:g}", (result.mu, ax.get_ylim()[1]),
                xytext=(4, -12), textcoords="offset points", fontsize=8, color="0.3")
    ax.set_yscale("log")
    plain = FuncFormatter(lambda value, _: f"{value:g}")
    ax.yaxis.set_major_formatter(plain)
    ax.yaxis.set_minor_formatter(plain)
    ax.tick_params(axis="y", which="minor", labelsize=7)
    ax.set_xlabel("mu")
    ax.set_ylabel("mean relative RMS error (%)")
    ax.set_title(f"{result.title}, {result.n_components} components", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    files.append(folder / "error_vs_mu.png")
    fig.savefig(files[-1], dpi=110)
    return files
