"""The pseudo-inverse, its factorization and the BLAS pool guard, against dense algebra."""

import multiprocessing
import os
import threading

import numpy as np
import pytest
import scipy.sparse as sp
import threadpoolctl
from conftest import exit_code, igl_laplacian

from skrpca import Laplacian, RegularizedPCA, path_laplacian
from skrpca import _operators


@pytest.fixture(scope="module")
def mesh_laplacian(small_mesh):
    return igl_laplacian(*small_mesh)


def numpy_pinv(laplacian):
    inv_sqrt = 1 / np.sqrt(laplacian.mass)
    L = laplacian.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    return np.linalg.pinv(L, rcond=1e-10, hermitian=True)


def test_apply_pinv_is_the_pseudo_inverse(mesh_laplacian):
    Y = np.random.default_rng(1).normal(size=(mesh_laplacian.n_vertices, 4))
    expected = numpy_pinv(mesh_laplacian) @ Y
    np.testing.assert_allclose(_operators.apply_pinv(mesh_laplacian, Y), expected, atol=1e-9)
    np.testing.assert_allclose(_operators.apply_pinv(mesh_laplacian, Y[:, 0]), expected[:, 0],
                               atol=1e-9)
    np.testing.assert_allclose(_operators.dense_pinv(mesh_laplacian),
                               numpy_pinv(mesh_laplacian), atol=1e-9)


def test_apply_pinv_with_several_components():
    # Two chains, one with an isolated vertex: three components.
    W = sp.block_diag([path_laplacian(5).stiffness, path_laplacian(7).stiffness,
                       sp.csr_matrix((1, 1))]).tocsr()
    laplacian = Laplacian(W, np.linspace(0.5, 2.0, 13))
    assert laplacian.n_connected_components == 3
    Y = np.random.default_rng(2).normal(size=(13, 3))
    np.testing.assert_allclose(_operators.apply_pinv(laplacian, Y),
                               numpy_pinv(laplacian) @ Y, atol=1e-10)


def test_regularized_operator_matches_its_dense_form(mesh_laplacian):
    rng = np.random.default_rng(3)
    n = mesh_laplacian.n_vertices
    G = rng.normal(size=(n, 3))
    forced = np.linalg.qr(rng.normal(size=(n, 2)))[0]
    Pi = np.eye(n) - forced @ forced.T
    expected = Pi @ (G @ G.T + 0.7 * numpy_pinv(mesh_laplacian)) @ Pi
    op = _operators.regularized_operator(mesh_laplacian, G, 0.7, forced)
    V = rng.normal(size=(n, 4))
    np.testing.assert_allclose(op @ V, expected @ V, atol=1e-8)
    np.testing.assert_allclose(op @ V[:, 0], expected @ V[:, 0], atol=1e-8)


@pytest.mark.parametrize("width", [1, 3])
@pytest.mark.parametrize("order", ["C", "F"])
def test_remove_span_removes_the_span_in_place(width, order):
    rng = np.random.default_rng(4)
    basis = np.linalg.qr(rng.standard_normal((50, width)))[0]
    original = rng.standard_normal((50, 4))
    vectors = np.array(original, order=order)
    coefficients = _operators.remove_span(basis, vectors, np.empty_like(vectors))
    expected = original - basis @ np.linalg.lstsq(basis, original, rcond=None)[0]
    np.testing.assert_allclose(vectors, expected, atol=1e-14)
    np.testing.assert_allclose(coefficients, basis.T @ original, atol=1e-14)
    one = original[:, 0].copy()  # a single vector
    _operators.remove_span(basis, one, np.empty_like(one))
    np.testing.assert_allclose(one, expected[:, 0], atol=1e-14)


def test_indefinite_stiffness_is_reported_by_every_solver():
    # Edge weights a, b, c of a triangle graph: symmetric, zero row sums and a
    # nonnegative diagonal, but indefinite: x = (0, 1, -1) gives a + b + 4c < 0.
    a, b, c = 1.0, 1.0, -0.9
    W = np.array([[a + b, -a, -b], [-a, a + c, -c], [-b, -c, b + c]])
    with pytest.raises(ValueError, match="not positive semidefinite"):
        Laplacian(W, np.ones(3))._factor()
    for solver in ["dense", "arpack", "krylov"]:
        with pytest.raises(ValueError, match="not positive semidefinite"):
            RegularizedPCA(1, laplacian=Laplacian(W, np.ones(3)), solver=solver).fit(
                np.eye(3)[:2])


def test_flip_signs_makes_the_largest_entry_positive():
    rows = np.array([[0.1, -0.9, 0.2], [0.0, 0.0, 0.0], [0.5, 0.1, -0.2]])
    flipped = _operators.flip_signs(rows.copy())
    np.testing.assert_array_equal(flipped, [[-0.1, 0.9, -0.2], [0, 0, 0], [0.5, 0.1, -0.2]])


@pytest.mark.parametrize("setting", [None, 1, 2, -1])
def test_one_blas_pool_runs_at_a_time_and_restores(setting):
    pools = _operators._blas_pools()
    if not pools:
        pytest.skip("numpy and scipy share one BLAS here: nothing to balance")
    before = {owner: [lib.num_threads for lib, _ in libs] for owner, libs in pools.items()}
    own = [threads for _, threads in pools["scipy"]]
    wanted = {None: own, 1: [1] * len(own), 2: [2] * len(own),
              -1: [os.cpu_count()] * len(own)}[setting]
    previous = _operators.set_num_threads(setting)
    try:
        with _operators.one_blas_pool("scipy"):
            assert all(lib.num_threads == 1 for lib, _ in pools["numpy"])
            assert all(lib.num_threads == 1 for lib, _ in pools.get("openmp", []))
            assert [lib.num_threads for lib, _ in pools["scipy"]] == wanted
    finally:
        assert _operators.set_num_threads(previous) == setting
    after = {owner: [lib.num_threads for lib, _ in libs] for owner, libs in pools.items()}
    assert after == before


def test_one_blas_pool_sizes_and_restores_the_pools_of_overlapping_threads():
    # Two threads in one_blas_pool: the first enters and leaves first, the second
    # leaves last. Each runs with the BLAS pools and its own OpenMP pool at one
    # thread, and afterwards the sizes are those from before, even where this thread
    # had set the BLAS pools last (which, by threadpoolctl's rule, leaves the
    # others' settings ignored while it lives).
    if not _operators._blas_pools():
        pytest.skip("numpy and scipy share one BLAS here: nothing to balance")

    def sizes(api):
        return [info["num_threads"] for info in threadpoolctl.threadpool_info()
                if info["user_api"] == api]

    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = sizes("blas")
        openmp_before = sizes("openmp")
        inside, openmp_after = [], []
        first_in, second_in, first_out = (threading.Event() for _ in range(3))

        def first():
            with _operators.one_blas_pool("numpy"):
                inside.append((sizes("blas"), sizes("openmp")))
                first_in.set()
                second_in.wait(60)
            first_out.set()
            openmp_after.append(sizes("openmp"))

        def second():
            first_in.wait(60)
            with _operators.one_blas_pool("numpy"):
                inside.append((sizes("blas"), sizes("openmp")))
                second_in.set()
                first_out.wait(60)
            openmp_after.append(sizes("openmp"))

        threads = [threading.Thread(target=first), threading.Thread(target=second)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(120)
        assert len(inside) == 2
        for blas, openmp in inside:
            assert blas == [1] * len(before)
            assert openmp == [1] * len(openmp_before)
        assert sizes("blas") == before == [2] * len(before)
        assert sizes("openmp") == openmp_before
        # OpenMP's setting is each thread's: each of the two is back to its own.
        assert len(openmp_after) == 2 and all(
            after == openmp_before for after in openmp_after)


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(),
                    reason="no fork here")
def test_a_process_forked_during_another_threads_fit_restores_the_pools_from_before():
    # The parent forks while a thread is in one_blas_pool (the BLAS pools at one thread)
    # and threadpoolctl's own lock is held. The child does not wait on that lock, and
    # its next one_blas_pool leaves the pools at their sizes from before that fit.
    if not _operators._blas_pools():
        pytest.skip("numpy and scipy share one BLAS here: nothing to balance")
    shared = getattr(threadpoolctl, "OpenBLASController", None)
    lock = getattr(getattr(shared, "_SHARED_STATE", None), "lock", None)

    def sizes():
        return [info["num_threads"] for info in threadpoolctl.threadpool_info()
                if info["user_api"] == "blas"]

    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = sizes()
        entered, release = threading.Event(), threading.Event()

        def fit():
            with _operators.one_blas_pool("numpy"):
                entered.set()
                release.wait(120)

        def child():
            if lock is not None:
                lock.release()  # held across the fork by this thread
            with _operators.one_blas_pool("numpy"):
                pass
            os._exit(0 if sizes() == before else 1)

        thread = threading.Thread(target=fit)
        thread.start()
        try:
            assert entered.wait(60) and sizes() == [1] * len(before)
            if lock is not None:
                lock.acquire()
            try:
                process = multiprocessing.get_context("fork").Process(target=child)
                process.start()
            finally:
                if lock is not None:
                    lock.release()
            code = exit_code(process)
        finally:
            release.set()
            thread.join()
        assert code == 0  # None: the child waited; 1: other pool sizes
        assert sizes() == before


def test_set_num_threads_defaults_to_one_and_refuses_bad_values():
    assert _operators._POOL_STATE["threads"] == 1
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ValueError, match="n_threads must be a positive int, -1"):
            _operators.set_num_threads(bad)
    assert _operators._POOL_STATE["threads"] == 1
