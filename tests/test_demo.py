"""The experiment end to end on a small synthetic pose set, and its command line."""

import csv
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

from skrpca import RegularizedPCA, _demo, cotangent_laplacian, poses_to_samples
from skrpca import __main__ as cli
from skrpca.datasets import _loaders, make_articulated

MU_GRID = [1e-2, 1.0, 100.0]
N_COMPONENTS = 20


def rms(truth, approx, mass):
    """Area-weighted RMS distance over the bounding-box diagonal, written out again here."""
    squared = ((truth - approx) ** 2).sum(axis=1)
    diagonal = np.sqrt(((truth.max(axis=0) - truth.min(axis=0)) ** 2).sum())
    return np.sqrt((squared * mass).sum() / mass.sum()) / diagonal


def project(basis_rows, mass, X):
    """A-orthogonal projection onto the span of ``basis_rows`` (any basis), by least squares."""
    root = np.sqrt(mass)
    Q, _ = np.linalg.qr((basis_rows * root).T)
    return ((X * root) @ Q @ Q.T) / root


def poses_of(X):
    return [X[3 * p : 3 * p + 3].T for p in range(len(X) // 3)]


@pytest.fixture(scope="module")
def shape():
    return make_articulated(n_poses=5, resolution=3, random_state=0)


@pytest.fixture(scope="module")
def run(shape, tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo")
    result = _demo.run_demo(
        shape, n_components=N_COMPONENTS, mu_grid=MU_GRID, output=folder, verbose=False
    )
    return result, folder


def test_split_and_shapes(run):
    result, _ = run
    assert result.train_names == ["rest", "pose-1"]
    assert result.test_names == ["pose-2", "pose-3", "pose-4"]
    assert sorted(result.errors) == ["LBO", "PCA", "hybrid"]
    assert all(values.shape == (3,) for values in result.errors.values())
    np.testing.assert_array_equal(result.mu_grid, MU_GRID)


def reconstructions_by_hand(shape, mu):
    """The test poses (2 on) reconstructed in each basis, worked out by hand, as rows."""
    V = shape.vertices
    laplacian = cotangent_laplacian((V[0], shape.faces))
    mass = laplacian.mass
    X_train, X_test = poses_to_samples(V[:2]), poses_to_samples(V[2:])
    # (a) the first eigenfunctions of W v = lambda A v, densely;
    _, vectors = scipy.linalg.eigh(
        laplacian.stiffness.toarray(), np.diag(mass), subset_by_index=[0, N_COMPONENTS - 1]
    )
    # (b) PCA of two poses spans exactly their six coordinate functions;
    # (c) the hybrid at mu, projected by hand.
    P = RegularizedPCA(N_COMPONENTS, mu=mu, laplacian=laplacian,
                       center=False).fit(X_train).components_
    return mass, {"LBO": project(vectors.T, mass, X_test),
                  "PCA": project(X_train, mass, X_test),
                  "hybrid": (X_test * mass) @ P.T @ P}


def test_errors_match_an_independent_computation(run, shape):
    result, _ = run
    mass, reconstructions = reconstructions_by_hand(shape, result.mu)
    for method, rtol in (("LBO", 1e-8), ("PCA", 1e-6), ("hybrid", 1e-8)):
        errors = [rms(t, r, mass)
                  for t, r in zip(shape.vertices[2:], poses_of(reconstructions[method]))]
        np.testing.assert_allclose(result.errors[method], errors, rtol=rtol)


def test_mu_is_chosen_on_the_training_poses_only(run, shape):
    result, _ = run
    V = shape.vertices
    laplacian = cotangent_laplacian((V[0], shape.faces))
    # Leave one training pose out: fit on the other, measure the held-out one.
    expected = []
    for mu in MU_GRID:
        errors = []
        for fit, held in ((1, 0), (0, 1)):
            model = RegularizedPCA(N_COMPONENTS, mu=mu, laplacian=laplacian, center=False)
            P = model.fit(poses_to_samples(V[[fit]])).components_
            X = poses_to_samples(V[[held]])
            approx = poses_of((X * laplacian.mass) @ P.T @ P)[0]
            errors.append(rms(V[held], approx, laplacian.mass))
        expected.append(np.mean(errors))
    np.testing.assert_allclose(result.cv_errors, expected, rtol=1e-8)
    assert result.mu == MU_GRID[int(np.argmin(expected))]
    assert result.errors["hybrid"].mean() == pytest.approx(
        result.test_curve[MU_GRID.index(result.mu)]
    )


def test_hybrid_represents_new_poses_better_than_either_basis(run):
    means = run[0].mean_errors()
    assert means["hybrid"] < 0.65 * means["LBO"]
    assert means["hybrid"] < 0.65 * means["PCA"]


def test_files_written(run, shape):
    result, folder = run
    from skrpca import read_mesh

    meshes = sorted((folder / "meshes").glob("*.ply"))
    assert [p.name for p in meshes] == sorted(
        f"{name}-{method}.ply" for name in result.test_names for method in ["LBO", "PCA", "hybrid"])
    # The reconstruction of the first test pose in each basis, worked out by hand.
    _, reconstructions = reconstructions_by_hand(shape, result.mu)
    for method, reconstruction in reconstructions.items():
        vertices, faces = read_mesh(folder / "meshes" / f"{result.test_names[0]}-{method}.ply")
        np.testing.assert_array_equal(faces, shape.faces)
        np.testing.assert_allclose(vertices, poses_of(reconstruction)[0], rtol=0,
                                   atol=1e-6 * np.abs(shape.vertices[2]).max())
    with open(folder / "errors.csv") as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ["pose", "LBO error", "PCA error", "hybrid error"]
    assert [row[0] for row in rows[1:]] == result.test_names + ["mean"]
    np.testing.assert_allclose(
        [float(row[3]) for row in rows[1:-1]], result.errors["hybrid"], rtol=1e-5
    )
    pytest.importorskip("matplotlib")
    for name in ("reconstructions.png", "reconstruction.png", "error_vs_mu.png"):
        content = (folder / name).read_bytes()
        assert content[:8] == b"\x89PNG\r\n\x1a\n" and len(content) > 10_000


def test_table_lists_every_test_pose(run):
    result, _ = run
    lines = result.table().splitlines()
    assert lines[0].split() == ["pose", "LBO", "PCA", "hybrid"]
    assert [line.split()[0] for line in lines[1:-1]] == result.test_names + ["mean"]
    hybrid_mean = float(lines[-2].split()[3].rstrip("%"))
    assert hybrid_mean == pytest.approx(100 * result.errors["hybrid"].mean(), abs=1e-3)
    assert f"mu = {result.mu:g}" in lines[-1]


def test_figures_skipped_without_matplotlib(shape, tmp_path, monkeypatch, capsys):
    from skrpca import _plotting

    def missing():
        raise ImportError("plotting needs matplotlib: pip install 'skrpca[plot]'.")

    monkeypatch.setattr(_plotting, "_require_matplotlib", missing)
    result = _demo.run_demo(
        shape, n_components=10, mu_grid=[1.0], output=tmp_path, test=["pose-4"]
    )
    assert "figures skipped: plotting needs matplotlib" in capsys.readouterr().out
    assert [path.name for path in result.files if path.suffix != ".ply"] == ["errors.csv"]


def test_align_option_removes_a_rigid_motion(shape):
    # A test pose turned by 90 degrees and moved is far from the span of the training
    # poses (PCA), unless the poses are first aligned to the first training pose.
    moved = shape.vertices.copy()
    moved[3] = moved[3] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) + 5.0
    data = {"vertices": moved, "faces": shape.faces, "names": shape.names}
    kwargs = {"n_components": 10, "mu_grid": [0.1], "test": ["pose-3"], "output": None,
              "verbose": False}
    aligned = _demo.run_demo(data, align=True, **kwargs)
    unaligned = _demo.run_demo(data, **kwargs)
    assert aligned.errors["PCA"][0] < 0.2 * unaligned.errors["PCA"][0]


def test_auto_dataset(monkeypatch):
    assert _demo._pose_set("auto").title == "TOSCA horse"
    monkeypatch.setattr(_loaders, "_is_available", lambda name: False)
    assert _demo._pose_set("auto").title.startswith("synthetic")


def test_sumner_tests_on_the_gallop_frames():
    data = _demo._pose_set("sumner")
    assert len(data.default_test) == 24
    assert all(name.startswith("gallop-") for name in data.default_test)
    # Training on two of them tests on the other 22.
    result = _demo.run_demo("sumner", train=["gallop-0001", "gallop-0012"], n_components=10,
                            mu_grid=[0.01], output=None, figures=False, verbose=False)
    assert len(result.test_names) == 22
    assert not {"gallop-0001", "gallop-0012"} & set(result.test_names)
    # Training on all of them leaves the set's own test poses empty, and says so.
    with pytest.raises(ValueError, match="the pose set's own test poses are all training"):
        _demo.run_demo("sumner", train=list(data.default_test), output=None, verbose=False)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"train": ["nope"]}, "unknown training pose 'nope'"),
        ({"train": [0, 0]}, "repeat a pose"),
        ({"train": [0]}, "at least two training poses"),
        ({"test": [1]}, r"both training and test poses"),
        ({"test": []}, "no test poses"),
        ({"train": [0, 1, 2, 3, 4]}, "no test poses"),
        ({"n_components": 956}, "smaller than the number of vertices"),
        ({"n_components": 0}, "n_components must be >= 1"),
        ({"mu_grid": [0.0, 1.0]}, "positive numbers"),
        ({"mu_grid": []}, "positive numbers"),
    ],
)
def test_run_demo_rejects(shape, kwargs, match):
    with pytest.raises(ValueError, match=match):
        _demo.run_demo(shape, output=None, verbose=False, **kwargs)


def test_run_demo_rejects_bad_data(shape):
    with pytest.raises(ValueError, match="dataset must be one of"):
        _demo.run_demo("horses", output=None, verbose=False)
    with pytest.raises(ValueError, match="needs 'faces'"):
        _demo.run_demo({"vertices": shape.vertices}, output=None, verbose=False)
    with pytest.raises(ValueError, match="one name per pose; got 2 names"):
        _demo.run_demo({"vertices": shape.vertices, "faces": shape.faces, "names": ["a", "b"]},
                       output=None, verbose=False)
    with pytest.raises(ValueError, match="needs triangle meshes, and these poses have no "
                                         "faces .*knn_laplacian"):
        _demo.run_demo({"vertices": shape.vertices, "faces": np.zeros((0, 3), dtype=int)},
                       output=None, verbose=False)
    with pytest.raises(ValueError, match="at least three poses"):
        _demo.run_demo(
            {"vertices": shape.vertices[:2], "faces": shape.faces}, output=None, verbose=False
        )


def test_the_default_training_poses_are_the_first_two_whatever_their_names(shape):
    # Poses named "1", "2", ... (files 1.ply, 2.ply, ...): the default [0, 1] was
    # resolved by name first, and "1" named the first pose, as 0 did by position.
    data = {"vertices": shape.vertices[:4], "faces": shape.faces, "names": ["1", "2", "3", "4"]}
    result = _demo.run_demo(data, n_components=5, mu_grid=[0.1], output=None, verbose=False)
    assert result.train_names == ["1", "2"]
    data["names"] = ["2", "0", "1", "3"]
    result = _demo.run_demo(data, n_components=5, mu_grid=[0.1], output=None, verbose=False)
    assert result.train_names == ["2", "0"]


def test_an_output_that_cannot_be_made_is_refused_before_any_work(shape, tmp_path,
                                                                  monkeypatch):
    (tmp_path / "afile").write_text("")

    def fail(*args, **kwargs):
        raise AssertionError("the data were read before the output was checked")

    monkeypatch.setattr(_demo, "_pose_set", fail)
    with pytest.raises(ValueError, match="cannot be made: .*afile.* is a file"):
        _demo.run_demo(shape, output=tmp_path / "afile" / "results", verbose=False)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "meshes").write_text("")
    with pytest.raises(ValueError, match="holds a file .*meshes.* where the demo writes"):
        _demo.run_demo(shape, output=tmp_path / "out", verbose=False)
    (tmp_path / "out" / "meshes").unlink()
    (tmp_path / "out" / "errors.csv").mkdir()
    with pytest.raises(ValueError, match="holds a folder 'errors.csv' where the demo writes"):
        _demo.run_demo(shape, output=tmp_path / "out", verbose=False)


def test_an_output_where_a_write_fails_is_refused_before_any_work(shape, tmp_path,
                                                                  monkeypatch):
    # What a read-only mount or /proc does (the permission bits may say it is writable).
    def refuse(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(_demo.tempfile, "TemporaryFile", refuse)
    monkeypatch.setattr(_demo, "_pose_set", refuse)
    with pytest.raises(ValueError, match="cannot be written: .* is not writable .Read-only"):
        _demo.run_demo(shape, output=tmp_path / "new" / "results", verbose=False)


def test_files_of_an_earlier_run_are_named(shape, tmp_path, capsys):
    kwargs = {"n_components": 5, "mu_grid": [0.1], "output": tmp_path, "figures": False}
    _demo.run_demo(shape, **kwargs)
    capsys.readouterr()
    _demo.run_demo(shape, test=["pose-2"], **kwargs)
    out = capsys.readouterr().out
    assert "files of the demo's in " in out and "are from an earlier run" in out
    _demo.run_demo(shape, test=["pose-2"], **kwargs)
    assert "earlier run" in capsys.readouterr().out  # the other poses' meshes remain
    # A file of another kind is the user's, not the demo's.
    other = tmp_path / "other"
    other.mkdir()
    (other / "my_notes.txt").write_text("notes")
    _demo.run_demo(shape, **{**kwargs, "output": other})
    assert "earlier run" not in capsys.readouterr().out


# --- command line --------------------------------------------------------------------------


def write_obj(path, vertices, faces):
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_cli_on_mesh_files(shape, tmp_path, capsys):
    files = [
        write_obj(tmp_path / f"{name}.obj", pose, shape.faces)
        for name, pose in zip(shape.names[:4], shape.vertices[:4])
    ]
    status = cli.main([
        "demo", "--meshes", *files, "--train", "pose-1", "rest", "--n-components", "10",
        "--mu-grid", "0.1", "1", "--no-figures", "--output", str(tmp_path / "out"),
    ])
    out = capsys.readouterr().out
    assert status == 0
    assert "train on pose-1, rest" in out and "choosing mu" in out
    table = out[out.index("pose     "):].splitlines()
    assert [line.split()[0] for line in table[1:4]] == ["pose-2", "pose-3", "mean"]
    # The options reached the run: its errors are those of the same run called directly.
    direct = _demo.run_demo(meshes=files, train=["pose-1", "rest"], n_components=10,
                            mu_grid=[0.1, 1], output=None, figures=False, verbose=False)
    with open(tmp_path / "out" / "errors.csv") as stream:
        rows = list(csv.reader(stream))[1:-1]
    for column, method in enumerate(["LBO", "PCA", "hybrid"], start=1):
        np.testing.assert_allclose([float(row[column]) for row in rows],
                                   direct.errors[method], rtol=1e-5)


def test_cli_reports_bad_input(shape, tmp_path, capsys):
    status = cli.main(["demo", "--meshes", str(tmp_path / "absent.obj"), "--quiet"])
    assert status == 2
    assert "skrpca demo: error: no such mesh file" in capsys.readouterr().err
    # An output that is a file, and files of one name in several folders.
    (tmp_path / "a-file").write_text("")
    status = cli.main(["demo", "--dataset", "synthetic", "--output", str(tmp_path / "a-file"),
                       "--quiet"])
    assert status == 2
    assert "is a file; give a folder" in capsys.readouterr().err
    files = []
    for k, pose in enumerate(shape.vertices[:4]):
        (tmp_path / f"d{k}").mkdir()
        files.append(write_obj(tmp_path / f"d{k}" / "pose.obj", pose, shape.faces))
    assert cli.main(["demo", "--meshes", *files, "--quiet"]) == 2
    assert "['pose'] name more than one file" in capsys.readouterr().err


def test_cli_without_command_prints_help(capsys):
    assert cli.main([]) == 2
    assert "demo" in capsys.readouterr().out


def test_python_dash_m():
    completed = subprocess.run(
        [sys.executable, "-m", "skrpca", "demo", "--help"],
        capture_output=True, text=True, check=True,
    )
    assert "--n-components" in completed.stdout and "leave-one-pose-out" in completed.stdout


def test_completion_errors_match_a_dense_conditional(run, shape):
    result, _ = run
    from skrpca import patch_around

    V = shape.vertices
    laplacian = cotangent_laplacian((V[0], shape.faces))
    mass = laplacian.mass
    X_train = poses_to_samples(V[:2])
    models = {"PCA": RegularizedPCA(6, mu=0.0, laplacian=laplacian, center=False),
              "hybrid": RegularizedPCA(N_COMPONENTS, mu=result.mu, laplacian=laplacian,
                                       center=False),
              "LBO": RegularizedPCA(N_COMPONENTS, mu=1e4, laplacian=laplacian, center=False)}
    centers = np.random.default_rng(0).integers(0, V.shape[1], size=3)
    for method, model in models.items():
        cov = model.fit(X_train).get_covariance()
        for i, (pose, center) in enumerate(zip(V[2:], centers)):
            hidden = patch_around(pose, center)
            seen = ~hidden
            if method == "PCA":
                # No remainder (6 components for 6 rows): the conditional mean is the
                # A-weighted least-squares fit of the visible vertices in the basis.
                P, root = model.components_.T, np.sqrt(mass[seen])[:, None]
                w = np.linalg.lstsq(P[seen] * root, pose[seen] * root, rcond=None)[0]
                completed = P[hidden] @ w
            else:  # the model's mean is 0 (center=False)
                gain = np.linalg.solve(cov[np.ix_(seen, seen)], cov[np.ix_(seen, hidden)]).T
                completed = gain @ pose[seen]
            expected = rms(pose[hidden], completed, mass[hidden])
            expected *= np.linalg.norm(np.ptp(pose[hidden], axis=0))  # rms() divides by the
            expected /= np.linalg.norm(np.ptp(pose, axis=0))  # patch's diagonal, not the pose's
            assert result.completion[method][i] == pytest.approx(expected, rel=1e-5)
    assert set(result.completion) == {"LBO", "PCA", "hybrid"}
