"""The eigen solvers and the pseudo-inverse, against dense linear algebra."""

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
from conftest import igl_laplacian

from skrpca import ConvergenceError, Laplacian, RegularizedPCA, path_laplacian
from skrpca import _solvers


@pytest.fixture(scope="module")
def mesh_laplacian(small_mesh):
    return igl_laplacian(*small_mesh)


@pytest.fixture(scope="module")
def problem(mesh_laplacian, small_mesh):
    V, _ = small_mesh
    rng = np.random.default_rng(0)
    X = np.vstack([V.T * (1 + 0.1 * rng.normal()) for _ in range(3)])
    G = (X * np.sqrt(mesh_laplacian.mass)).T / np.sqrt(len(X) - 1)
    return mesh_laplacian, G


def dense_operator(laplacian, G, t, forced):
    """``Pi (G G^T + t L^+) Pi`` from numpy's pinv, independently of the package."""
    inv_sqrt = 1 / np.sqrt(laplacian.mass)
    L = laplacian.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    M = G @ G.T + t * np.linalg.pinv(L, rcond=1e-10, hermitian=True)
    if forced is not None:
        Pi = np.eye(len(M)) - forced @ forced.T
        M = Pi @ M @ Pi
    return M


def test_apply_pinv_is_the_pseudo_inverse(mesh_laplacian):
    rng = np.random.default_rng(1)
    Y = rng.normal(size=(mesh_laplacian.n_vertices, 4))
    inv_sqrt = 1 / np.sqrt(mesh_laplacian.mass)
    L = mesh_laplacian.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    expected = np.linalg.pinv(L, rcond=1e-10, hermitian=True) @ Y
    np.testing.assert_allclose(_solvers.apply_pinv(mesh_laplacian, Y), expected, atol=1e-9)
    np.testing.assert_allclose(_solvers.apply_pinv(mesh_laplacian, Y[:, 0]), expected[:, 0],
                               atol=1e-9)


def test_apply_pinv_with_several_components():
    # Two chains, one with an isolated vertex: three components.
    W = sp.block_diag([path_laplacian(5).stiffness, path_laplacian(7).stiffness,
                       sp.csr_matrix((1, 1))]).tocsr()
    mass = np.linspace(0.5, 2.0, 13)
    laplacian = Laplacian(W, mass)
    assert laplacian.n_connected_components == 3
    Y = np.random.default_rng(2).normal(size=(13, 3))
    inv_sqrt = 1 / np.sqrt(mass)
    L = W.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    np.testing.assert_allclose(_solvers.apply_pinv(laplacian, Y),
                               np.linalg.pinv(L, rcond=1e-10, hermitian=True) @ Y, atol=1e-10)


def test_smallest_nonzero_eigenvalue(mesh_laplacian):
    W = mesh_laplacian.stiffness.toarray()
    expected = scipy.linalg.eigh(W, np.diag(mesh_laplacian.mass), eigvals_only=True)[1]
    fresh = Laplacian(mesh_laplacian.stiffness, mesh_laplacian.mass)
    assert _solvers.smallest_nonzero_eigenvalue(fresh, dense=False) == pytest.approx(
        expected, rel=1e-10)
    assert _solvers.smallest_nonzero_eigenvalue(mesh_laplacian, dense=True) == pytest.approx(
        expected, rel=1e-10)
    assert _solvers.smallest_nonzero_eigenvalue(Laplacian(sp.csr_matrix((3, 3)),
                                                          np.ones(3))) is None


@pytest.mark.parametrize("use_forced", [True, False])
@pytest.mark.parametrize("t", [0.0, 1e-3, 1.0])
def test_arpack_matches_dense(problem, use_forced, t):
    laplacian, G = problem
    forced = _solvers.null_basis(laplacian) if use_forced else None
    n = 30
    reference = np.linalg.eigvalsh(dense_operator(laplacian, G, t, forced))[::-1][:n]
    if t == 0.0:
        n = 2  # only the data rank is nonzero; ask for well-separated pairs
        reference = reference[:n]
    rng = np.random.RandomState(0)
    values, vectors = _solvers.solve_arpack(laplacian, G, t, n, forced,
                                            v0=rng.uniform(-1, 1, laplacian.n_vertices))
    np.testing.assert_allclose(values, reference, rtol=1e-8, atol=1e-12 * reference[0])
    np.testing.assert_allclose(vectors.T @ vectors, np.eye(n), atol=1e-10)
    dense_values, _ = _solvers.solve_dense(laplacian, G, t, n, forced)
    np.testing.assert_allclose(dense_values, reference, rtol=1e-8, atol=1e-12 * reference[0])
    if forced is not None:
        assert np.abs(forced.T @ vectors).max() < 1e-10


def test_solvers_reject_too_many_components(problem):
    laplacian, G = problem
    n = laplacian.n_vertices
    with pytest.raises(ValueError, match="solver='arpack' needs n_components <"):
        _solvers.solve_arpack(laplacian, G, 1.0, n, None)


def test_superlu_fallback_matches_cholesky(mesh_laplacian, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_cholespy(name, *args, **kwargs):
        if name == "cholespy":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    fresh = Laplacian(mesh_laplacian.stiffness, mesh_laplacian.mass)
    monkeypatch.setattr(builtins, "__import__", no_cholespy)
    factor = _solvers.pinned_factor(fresh)
    monkeypatch.undo()
    assert factor.backend == "superlu"
    Y = np.random.default_rng(3).normal(size=(fresh.n_vertices, 2))
    np.testing.assert_allclose(_solvers.apply_pinv(fresh, Y),
                               _solvers.apply_pinv(mesh_laplacian, Y), atol=1e-9)


def test_indefinite_stiffness_is_reported():
    pytest.importorskip("cholespy")
    # Edge weights a, b, c of a triangle graph: symmetric, zero row sums and a
    # nonnegative diagonal, but indefinite: x = (0, 1, -1) gives a + b + 4c < 0.
    a, b, c = 1.0, 1.0, -0.9
    W = np.array([[a + b, -a, -b], [-a, a + c, -c], [-b, -c, b + c]])
    laplacian = Laplacian(W, np.ones(3))
    with pytest.raises(ValueError, match="not positive semidefinite"):
        _solvers.pinned_factor(laplacian)
    for solver in ["dense", "arpack"]:
        with pytest.raises(ValueError, match="not positive semidefinite"):
            RegularizedPCA(1, laplacian=Laplacian(W, np.ones(3)), solver=solver).fit(
                np.eye(3)[:2])


def test_auto_picks_dense_for_small_and_arpack_for_large():
    X = np.random.default_rng(4).normal(size=(4, 30))
    assert RegularizedPCA(3).fit(X).solver_ == "dense"
    lap = path_laplacian(1500)
    X = np.random.default_rng(5).normal(size=(4, 1500))
    model = RegularizedPCA(10, laplacian=lap, random_state=0).fit(X)
    assert model.solver_ == "arpack"
    dense = RegularizedPCA(10, laplacian=lap, solver="dense").fit(X)
    np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_, rtol=1e-8)
    assert RegularizedPCA(600, laplacian=lap).fit(X).solver_ == "dense"

def test_nested_components_are_reused(problem):
    laplacian, _ = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    X = np.random.default_rng(6).normal(size=(5, fresh.n_vertices))
    large = RegularizedPCA(40, mu=0.5, laplacian=fresh, solver="arpack", random_state=0).fit(X)
    small = RegularizedPCA(10, mu=0.5, laplacian=fresh, solver="arpack", random_state=0).fit(X)
    np.testing.assert_array_equal(small.components_, large.components_[:10])
    # A Laplacian without caches solves the small problem directly: same to tolerance.
    direct = RegularizedPCA(10, mu=0.5, laplacian=Laplacian(fresh.stiffness, fresh.mass),
                            solver="arpack", random_state=0).fit(X)
    np.testing.assert_allclose(direct.explained_variance_, small.explained_variance_, rtol=1e-9)
    overlap = direct.components_ @ (fresh.mass[:, None] * small.components_.T)
    np.testing.assert_allclose(np.abs(np.diag(overlap)), 1.0, atol=1e-6)


def test_one_blas_pool_runs_at_a_time_and_restores():
    pools = _solvers._blas_pools()
    if not pools:
        pytest.skip("numpy and scipy share one BLAS here: nothing to balance")
    before = {owner: [lib.num_threads for lib, _ in libs] for owner, libs in pools.items()}
    with _solvers._one_blas_pool("scipy"):
        assert all(lib.num_threads == 1 for lib, _ in pools["numpy"])
        assert [lib.num_threads for lib, _ in pools["scipy"]] == [
            threads for _, threads in pools["scipy"]]
    after = {owner: [lib.num_threads for lib, _ in libs] for owner, libs in pools.items()}
    assert after == before


def test_arpack_failures_raise_convergence_error(problem, monkeypatch):
    from scipy.sparse.linalg import ArpackNoConvergence

    laplacian, G = problem

    def no_convergence(*args, **kwargs):
        raise ArpackNoConvergence("no convergence", np.zeros(2), np.zeros((3, 2)))

    monkeypatch.setattr(_solvers, "eigsh", no_convergence)
    with pytest.raises(ConvergenceError, match=r"ARPACK did not converge for 5 eigenpairs "
                                               r"\(2 converged\)"):
        _solvers.solve_arpack(laplacian, G, 1.0, 5, None)
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    with pytest.raises(ConvergenceError, match="smallest nonzero Laplacian eigenvalue"):
        _solvers.smallest_nonzero_eigenvalue(fresh, dense=False)


@pytest.mark.parametrize("use_forced", [True, False])
def test_krylov_matches_dense_for_every_mu(problem, use_forced):
    laplacian, G = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    forced = _solvers.null_basis(fresh) if use_forced else None
    bases = []
    for t in [1e-3, 1.0, 30.0]:  # one basis serves all
        reference = np.linalg.eigvalsh(dense_operator(fresh, G, t, forced))[::-1][:20]
        values, vectors = _solvers.solve_krylov(fresh, G, t, 20, forced)
        np.testing.assert_allclose(values, reference, rtol=1e-8, atol=1e-12 * reference[0])
        np.testing.assert_allclose(vectors.T @ vectors, np.eye(20), atol=1e-10)
        if forced is not None:
            assert np.abs(forced.T @ vectors).max() < 1e-10
        bases.append(fresh._cache["data_krylov"])
    assert bases[0] is bases[1] is bases[2]


def folds_of(X, n_folds):
    """Training rows of a leave-one-block-out split of ``X``, and all rows."""
    blocks = np.array_split(np.arange(len(X)), n_folds)
    return [np.setdiff1d(np.arange(len(X)), block) for block in blocks] + [np.arange(len(X))]


def test_one_krylov_basis_serves_every_fold_and_the_refit(problem, monkeypatch):
    laplacian, _ = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    rng = np.random.default_rng(10)
    X = rng.normal(size=(8, fresh.n_vertices))
    monkeypatch.setattr(_solvers, "DENSE_MAX_VERTICES", 10)
    models, bases = [], []
    for rows in folds_of(X, 4):
        models.append(RegularizedPCA(20, mu=0.5, laplacian=fresh, random_state=0).fit(X[rows]))
        bases.append(fresh._cache.get("data_krylov"))
    monkeypatch.undo()
    # The first fit runs ARPACK and records its (centered) rows; the second builds one
    # basis from the union of both folds' rows, which spans the rest.
    assert [m.solver_ for m in models] == ["arpack"] + ["krylov"] * 4
    assert bases[0] is None and all(basis is bases[1] for basis in bases[1:])
    first, second = (X[rows] - X[rows].mean(axis=0) for rows in folds_of(X, 4)[:2])
    assert bases[1].n_start == np.linalg.matrix_rank(np.vstack([first, second]))
    for rows, model in zip(folds_of(X, 4), models):
        dense = RegularizedPCA(20, mu=0.5, laplacian=fresh, solver="dense").fit(X[rows])
        np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                                   rtol=1e-8)
        overlap = model.components_ @ (fresh.mass[:, None] * dense.components_.T)
        np.testing.assert_allclose(np.abs(np.diag(overlap)), 1.0, atol=1e-6)


def test_krylov_rebuilds_for_data_outside_its_span(problem):
    laplacian, G = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    _solvers.solve_krylov(fresh, G, 1.0, 10)
    first = fresh._cache["data_krylov"]
    other = np.random.default_rng(11).normal(size=G.shape)
    assert first.serves(G, None, 10) and not first.serves(other, None, 10)
    assert not first.serves(G, _solvers.null_basis(fresh), 10)  # built without constants
    values, _ = _solvers.solve_krylov(fresh, other, 1.0, 10)
    assert fresh._cache["data_krylov"] is not first
    reference = np.linalg.eigvalsh(dense_operator(fresh, other, 1.0, None))[::-1][:10]
    np.testing.assert_allclose(values, reference, rtol=1e-8)


def projector(basis):
    return basis @ basis.T


def test_union_span_grows_with_new_rows_and_starts_over_when_unrelated():
    rng = np.random.default_rng(12)
    rows = rng.normal(size=(60, 9))
    span = _solvers._union_span(None, rows[:, :4])
    assert span.shape == (60, 4)
    np.testing.assert_allclose(span.T @ span, np.eye(4), atol=1e-12)
    # Rows in the span: the same object back.
    assert _solvers._union_span(span, rows[:, :4] @ rng.normal(size=(4, 3))) is span
    # Two new rows: the union, as an independent orthonormalization gives it.
    grown = _solvers._union_span(span, rows[:, 2:6])
    expected = np.linalg.qr(rows[:, :6])[0]
    np.testing.assert_allclose(projector(grown), projector(expected), atol=1e-12)
    # Rows sharing nothing with a span more than twice their rank wide: start over.
    fresh = _solvers._union_span(grown, rows[:, 6:8])
    np.testing.assert_allclose(projector(fresh), projector(np.linalg.qr(rows[:, 6:8])[0]),
                               atol=1e-12)


def test_concurrent_krylov_solves_share_one_basis(problem):
    from concurrent.futures import ThreadPoolExecutor

    laplacian, G = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    ts = [1e-3, 0.1, 1.0, 10.0, 100.0, 0.5]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda t: _solvers.solve_krylov(fresh, G, t, 15), ts))
    for t, (values, vectors) in zip(ts, results):
        reference = np.linalg.eigvalsh(dense_operator(fresh, G, t, None))[::-1][:15]
        np.testing.assert_allclose(values, reference, rtol=1e-8, atol=1e-12 * reference[0])
        np.testing.assert_allclose(vectors.T @ vectors, np.eye(15), atol=1e-10)


def test_krylov_gives_up_rather_than_return_inexact_pairs(problem, monkeypatch):
    laplacian, G = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    basis = _solvers.DataKrylov(fresh, G, None, capacity=25)
    basis.extend(100)
    assert basis.size <= 25
    assert basis.solve(G, 1.0, 20, 1e-10) is None  # too small a space for 20 pairs
    # Through the estimator, ARPACK takes over and the answer is still right.
    monkeypatch.setattr(_solvers, "solve_krylov", lambda *a, **k: None)
    X = np.random.default_rng(8).normal(size=(4, fresh.n_vertices))
    model = RegularizedPCA(20, mu=1.0, laplacian=fresh, solver="krylov", random_state=0).fit(X)
    dense = RegularizedPCA(20, mu=1.0, laplacian=fresh, solver="dense").fit(X)
    assert model.solver_ == "arpack"
    np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_, rtol=1e-8)


def test_auto_uses_krylov_from_the_second_sparse_fit(problem, monkeypatch):
    laplacian, _ = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    X = np.random.default_rng(9).normal(size=(6, fresh.n_vertices))
    monkeypatch.setattr(_solvers, "DENSE_MAX_VERTICES", 10)
    models = [RegularizedPCA(n, mu=mu, laplacian=fresh, random_state=0).fit(X)
              for n, mu in ((20, 0.5), (20, 2.0), (20, 3.0), (10, 2.0), (10, 0.5))]
    monkeypatch.undo()
    # The last two are nested in earlier solutions and say which solver computed them.
    assert [m.solver_ for m in models] == ["arpack", "krylov", "krylov", "krylov", "arpack"]
    for model in models:
        dense = RegularizedPCA(model.n_components, mu=model.mu, laplacian=fresh,
                               solver="dense").fit(X)
        np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                                   rtol=1e-8)


def test_krylov_failure_is_remembered(problem, monkeypatch):
    laplacian, G = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    monkeypatch.setattr(_solvers.DataKrylov, "solve", lambda self, *a: None)
    assert _solvers.solve_krylov(fresh, G, 1.0, 10, None) is None
    assert fresh._cache["krylov_failed"] and "data_krylov" not in fresh._cache
    _solvers.record_sparse_solve(fresh, G, 10)
    _solvers.record_sparse_solve(fresh, G, 10)
    assert not _solvers.krylov_pays(fresh, G, 10, None)

def test_auto_skips_krylov_for_data_too_wide_for_its_basis(problem):
    laplacian, _ = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    capacity = _solvers._krylov_capacity(fresh, 10)
    width = capacity // _solvers.KRYLOV_MIN_STEPS  # the widest data that fit
    rng = np.random.default_rng(13)
    narrow = rng.normal(size=(fresh.n_vertices, width))
    wide = rng.normal(size=(fresh.n_vertices, width + 1))
    for _ in range(2):
        _solvers.record_sparse_solve(fresh, wide, 10)
    assert "data_span" not in fresh._cache  # nothing kept for a basis never built
    assert not _solvers.krylov_pays(fresh, wide, 10, None)
    _solvers.record_sparse_solve(fresh, narrow, 10)
    assert _solvers._spans(fresh._cache["data_span"], narrow)
    assert _solvers.krylov_pays(fresh, narrow, 10, None)


@pytest.mark.parametrize("mu, n_components, solver", [(1e-3, 6, "krylov"),
                                                       (10.0, 30, "arpack")])
def test_krylov_never_misses_a_component_the_data_do_not_reach(two_spheres, monkeypatch, mu,
                                                                n_components, solver):
    # Every sample is the same on the second sphere: centered, the data vanish on
    # it, and so does their Krylov space; at large mu the leading pairs live there.
    V, F = two_spheres
    laplacian = igl_laplacian(V, F)
    moving = laplacian.component_labels == 0
    X = np.tile(V[:, 0], (6, 1))
    X[:, moving] += np.random.default_rng(14).normal(size=(6, moving.sum()))
    monkeypatch.setattr(_solvers, "DENSE_MAX_VERTICES", 10)
    fits = [RegularizedPCA(n_components, mu=value, laplacian=laplacian,
                           random_state=0).fit(X) for value in (2 * mu, mu)]
    monkeypatch.undo()
    assert not laplacian._cache["data_krylov"].reaches_all
    for model in fits:
        dense = RegularizedPCA(n_components, mu=model.mu, laplacian=laplacian,
                               solver="dense").fit(X)
        np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                                   rtol=1e-8, atol=1e-12 * dense.explained_variance_[0])
    # At small mu the pairs of the static sphere are not among the leading 6 (two
    # constants and four data directions): the data Krylov space serves; at large mu
    # they are among the leading 30, and ARPACK takes over.
    assert fits[1].solver_ == solver


def test_krylov_start_block_spans_data_whatever_the_order_of_its_columns(problem):
    laplacian, _ = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    null = _solvers.null_basis(fresh)
    rng = np.random.default_rng(15)
    # A data span whose second direction is the constant: off the constants, the
    # middle column of the start block vanishes and the later ones must survive.
    span = np.linalg.qr(np.column_stack([rng.normal(size=fresh.n_vertices), null[:, 0],
                                         rng.normal(size=(fresh.n_vertices, 2))]))[0]
    basis = _solvers.DataKrylov(fresh, span, null, 100)
    assert basis.n_start == 3
    projected = span - null @ (null.T @ span)
    assert _solvers._spans(basis.B[:, :3], projected)
    assert basis.serves(span, null, 100)


def test_krylov_rebuilds_for_data_just_outside_its_span(problem):
    laplacian, G = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    _solvers.solve_krylov(fresh, G, 1.0, 10)
    first = fresh._cache["data_krylov"]
    start = first.B[:, :first.n_start]
    rng = np.random.default_rng(16)
    E = rng.normal(size=G.shape)
    E -= start @ (start.T @ E)
    near = G + 3e-10 * np.linalg.norm(G) * E / np.linalg.norm(E)
    assert not first.serves(near, None, 10)  # too far out to converge in this basis
    values, _ = _solvers.solve_krylov(fresh, near, 1.0, 10)
    reference = np.linalg.eigvalsh(dense_operator(fresh, near, 1.0, None))[::-1][:10]
    np.testing.assert_allclose(values, reference, rtol=1e-8)
    assert "krylov_failed" not in fresh._cache


def test_krylov_declines_zero_data_and_other_forced_subspaces(problem):
    laplacian, G = problem
    fresh = Laplacian(laplacian.stiffness, laplacian.mass)
    assert _solvers.solve_krylov(fresh, np.zeros_like(G), 1.0, 10) is None
    assert "krylov_failed" not in fresh._cache and "data_krylov" not in fresh._cache
    other = np.linalg.qr(np.random.default_rng(17).normal(size=(fresh.n_vertices, 2)))[0]
    with pytest.raises(ValueError, match="forced=None or the null basis"):
        _solvers.solve_krylov(fresh, G, 1.0, 10, other)
