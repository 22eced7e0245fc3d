"""The Laplacian type and the path Laplacian."""

import collections
import copy
import gc
import multiprocessing
import os
import pickle
import threading
import weakref

import joblib
import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
from conftest import exit_code
from sklearn.base import clone

from skrpca import Laplacian, RegularizedPCA, path_laplacian


def test_path_laplacian_spectrum_is_the_dct():
    n = 12
    lap = path_laplacian(n)
    values = scipy.linalg.eigh(lap.stiffness.toarray(), eigvals_only=True)
    expected = 4 * np.sin(np.pi * np.arange(n) / (2 * n)) ** 2
    np.testing.assert_allclose(values, expected, atol=1e-12)
    np.testing.assert_array_equal(lap.mass, np.ones(n))
    assert lap.n_connected_components == 1


def test_path_laplacian_of_one_vertex_is_zero():
    lap = path_laplacian(1)
    assert lap.stiffness.shape == (1, 1) and lap.stiffness.nnz == 0
    assert lap.n_connected_components == 1


@pytest.mark.parametrize("n, error, match", [(0, ValueError, "n_vertices must be >= 1"),
                                             (2.0, TypeError, "n_vertices must be an integer")])
def test_path_laplacian_rejects(n, error, match):
    with pytest.raises(error, match=match):
        path_laplacian(n)


def test_components_and_constant_functions():
    W = sp.block_diag([path_laplacian(3).stiffness, sp.csr_matrix((1, 1)),
                       path_laplacian(2).stiffness]).tocsr()
    # Put the isolated vertex first to check the labels follow first appearance.
    order = np.array([3, 0, 1, 2, 4, 5])
    W = W[order][:, order]
    mass = np.array([4.0, 1.0, 2.0, 1.0, 0.5, 0.5])
    lap = Laplacian(W, mass)
    assert lap.n_connected_components == 3
    np.testing.assert_array_equal(lap.component_labels, [0, 1, 1, 1, 2, 2])
    constants = lap.constant_functions()
    np.testing.assert_allclose(constants.T @ (mass[:, None] * constants), np.eye(3))
    np.testing.assert_allclose(lap.stiffness @ constants, 0.0, atol=1e-14)
    np.testing.assert_allclose(constants[:, 1], [0, 0.5, 0.5, 0.5, 0, 0])


def test_clone_shares_and_pickle_drops_the_cache():
    lap = path_laplacian(30)
    X = np.random.default_rng(0).normal(size=(5, 30))
    bare = lap.nbytes
    RegularizedPCA(5, laplacian=lap).fit(X)
    assert set(lap._cache) == {"components", "factor", "lambda_1", "null_basis"}
    assert lap.nbytes > bare
    assert clone(RegularizedPCA(laplacian=lap)).laplacian is lap
    assert lap.__sklearn_clone__() is lap
    again = pickle.loads(pickle.dumps(lap))
    assert again._cache == {} and again.nbytes == bare
    assert (again.stiffness != lap.stiffness).nnz == 0
    np.testing.assert_array_equal(again.mass, lap.mass)
    lap.clear_cache()
    assert lap._cache == {} and lap.nbytes == bare


class Named(Laplacian):
    """A subclass of other arguments and an attribute of its own."""

    def __init__(self, n_vertices, name):
        chain = path_laplacian(n_vertices)
        super().__init__(chain.stiffness, chain.mass)
        self.name = name


class Reduced(Named):
    """A subclass that says how it pickles."""

    def __reduce__(self):
        return Reduced, (self.n_vertices, self.name)


def test_unpickled_copies_of_one_operator_are_one_object():
    # As clones share one Laplacian, the tasks of a parallel search (each sent its
    # estimator pickled) share the one a worker already unpickled, and its cache.
    lap = path_laplacian(30)
    X = np.random.default_rng(0).normal(size=(5, 30))
    first = pickle.loads(pickle.dumps(lap))
    assert first is not lap and first._cache == {}
    fitted = RegularizedPCA(5, laplacian=first).fit(X)
    again = pickle.loads(pickle.dumps(Laplacian(lap.stiffness, lap.mass)))
    assert again is first and "factor" in again._cache
    # The fit on it is the fit on a new operator (its cache depends on the operator only).
    fresh = RegularizedPCA(5, laplacian=Laplacian(lap.stiffness, lap.mass)).fit(X)
    np.testing.assert_array_equal(fitted.components_, fresh.components_)
    # Other matrices, or a subclass, are other objects.
    assert pickle.loads(pickle.dumps(path_laplacian(31))) is not first
    scaled = Laplacian(lap.stiffness, 2 * lap.mass)
    assert pickle.loads(pickle.dumps(scaled)) is not first
    for cls in (Named, Reduced):
        original = cls(30, "chain")
        for restored in [pickle.loads(pickle.dumps(original, protocol))
                       for protocol in range(pickle.HIGHEST_PROTOCOL + 1)] + [
                           copy.copy(original), copy.deepcopy(original)]:
            assert type(restored) is cls and restored.name == "chain" and restored is not original
            assert (restored.stiffness != lap.stiffness).nnz == 0 and restored._cache == {}
    # Outside a worker process nothing keeps an unpickled operator alive, and a copy is
    # a new object, without the cache.
    reference = weakref.ref(again)
    del first, again, fitted
    gc.collect()
    assert reference() is None
    kept = pickle.loads(pickle.dumps(lap))
    RegularizedPCA(5, laplacian=kept).fit(X)
    for copied in (copy.copy(kept), copy.deepcopy(kept)):
        assert copied is not kept and copied._cache == {}
        assert (copied.stiffness != kept.stiffness).nnz == 0
    # The state of earlier versions' pickles (the two matrices) still loads.
    old = Laplacian.__new__(Laplacian)
    old.__setstate__({"stiffness": lap.stiffness, "mass": lap.mass})
    assert (old.stiffness != lap.stiffness).nnz == 0 and old._cache == {}


def test_a_worker_keeps_the_last_two_operators_it_unpickled(monkeypatch):
    from skrpca import _laplacian

    monkeypatch.setattr(_laplacian.multiprocessing, "parent_process", lambda: object())
    monkeypatch.setattr(_laplacian, "_RESTORED_KEPT", collections.deque(maxlen=2))
    a, b = pickle.dumps(path_laplacian(10)), pickle.dumps(path_laplacian(11))
    first = pickle.loads(a)
    for data in (a, b, b):
        pickle.loads(data)
    # A, then B twice: both kept, each once, so A is still the one unpickled first.
    kept = list(_laplacian._RESTORED_KEPT)
    assert len(kept) == 2 and kept[0] is first and kept[1] is not first
    reference = weakref.ref(first)
    del first, kept
    gc.collect()
    assert reference() is not None and pickle.loads(a) is reference()


def _factor_in_a_task(laplacian):
    had = "factor" in laplacian._cache
    laplacian._factor()
    return os.getpid(), had


def test_a_worker_process_factors_an_operator_once_for_its_tasks():
    # Each task of joblib's process pool gets its arguments pickled.
    lap = path_laplacian(2000)
    results = joblib.Parallel(n_jobs=2, batch_size=1)(
        joblib.delayed(_factor_in_a_task)(lap) for _ in range(6))
    for pid in {pid for pid, _ in results}:
        assert [had for p, had in results if p == pid].count(False) == 1


def _use_in_a_forked_child(inherited, pickled):
    # Both the operator the child inherited and the one unpickling gives (the same,
    # through the registry) compute their cache.
    inherited._lambda_1()
    pickle.loads(pickled).eigenbasis(3)


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(),
                    reason="no fork here")
def test_a_process_forked_while_a_thread_fills_a_cache_does_not_wait_for_it():
    # A thread holds the operator's lock (as while it computes trace(L^+)) when the
    # process forks; that thread is not in the child, which must not wait for it.
    lap = path_laplacian(40)
    pickled = pickle.dumps(lap)
    restored = pickle.loads(pickled)  # in the registry, as after joblib.load
    holding, release = threading.Event(), threading.Event()

    def hold():
        with restored._lock:
            holding.set()
            release.wait(120)

    thread = threading.Thread(target=hold)
    thread.start()
    try:
        assert holding.wait(60)
        child = multiprocessing.get_context("fork").Process(
            target=_use_in_a_forked_child, args=(restored, pickled))
        child.start()
        code = exit_code(child)
    finally:
        release.set()
        thread.join()
    assert code == 0  # None: the child waited for the lock


def test_laplacian_is_immutable():
    W = path_laplacian(5).stiffness
    mass = np.full(5, 2.0)
    lap = Laplacian(W, mass)
    mass[0] = 7.0  # the input is copied
    assert lap.mass[0] == 2.0
    with pytest.raises(ValueError, match="read-only"):
        lap.mass[:2] *= 3
    with pytest.raises(ValueError, match="read-only"):
        lap.stiffness.data[0] = 5.0
    # Resizing the matrix given out, or rebinding its arrays, leaves the operator's.
    given = lap.stiffness
    given.resize(7, 7)
    given.data = given.data * 2
    assert lap.stiffness.shape == (5, 5) and (lap.stiffness != W).nnz == 0
    labels = lap.component_labels
    labels[0] = 3  # a copy: writable
    with pytest.raises(ValueError, match="read-only"):
        lap._components()[1][0] = 3
    with pytest.raises(AttributeError):
        lap.mass = np.ones(5)
    with pytest.raises(AttributeError):
        lap.stiffness = W


@pytest.mark.parametrize("n_vertices", [60, 1500])
def test_eigenbasis_is_the_known_spectrum(n_vertices):
    # The chain's eigenpairs: 4 sin(pi k / (2 n))^2 and the DCT-II basis.
    lap = path_laplacian(n_vertices)
    values, vectors = lap.eigenbasis(6)
    k = np.arange(6)
    np.testing.assert_allclose(values, 4 * np.sin(np.pi * k / (2 * n_vertices)) ** 2,
                               rtol=1e-9, atol=1e-14)
    i = np.arange(n_vertices)
    dct = np.cos(np.pi * np.outer(i + 0.5, k) / n_vertices)
    dct /= np.linalg.norm(dct, axis=0)
    np.testing.assert_allclose(np.abs(np.sum(dct * vectors, axis=0)), 1.0, atol=1e-8)
    # Signs: of the entries tied for the largest magnitude (the two ends of a DCT
    # mode), the first is positive.
    magnitude = np.abs(vectors)
    first = np.argmax(magnitude >= (1 - 1e-6) * magnitude.max(axis=0), axis=0)
    assert np.all(vectors[first, k] > 0)
    assert np.all(vectors[0, k] > 0)  # the chain's modes peak at both ends
    with pytest.raises(ValueError, match="read-only"):
        vectors[0, 0] = 1.0
    smaller_values, smaller = lap.eigenbasis(3)  # from the cached set
    np.testing.assert_array_equal(smaller, vectors[:, :3])
    assert lap.nbytes >= vectors.nbytes


def test_eigenbasis_of_a_mesh_against_dense_eigh(two_spheres):
    from conftest import igl_laplacian

    lap = igl_laplacian(*two_spheres)
    values, vectors = lap.eigenbasis(8)
    expected = scipy.linalg.eigh(lap.stiffness.toarray(), np.diag(lap.mass),
                                 eigvals_only=True)[:8]
    np.testing.assert_allclose(values, expected, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(vectors[:, :2], lap.constant_functions())
    np.testing.assert_allclose(vectors.T @ (lap.mass[:, None] * vectors), np.eye(8),
                               atol=1e-9)
    np.testing.assert_allclose(lap.stiffness @ vectors, lap.mass[:, None] * vectors * values,
                               atol=1e-8)
    with pytest.raises(ValueError, match="n_eigenpairs"):
        lap.eigenbasis(lap.n_vertices + 1)


@pytest.mark.parametrize("small", [1e-12, 1e-18])
def test_eigenbasis_of_a_spread_spectrum_holds_both_ends(small):
    # One vertex of mass `small` on a chain of 6: eigenvalues from about 1 to 1 / small.
    # Each is the Rayleigh quotient of its vector, summed edge by edge (a sum of squares,
    # accurate at both ends), and the largest is dense eigh's.
    chain = path_laplacian(6).stiffness
    mass = np.array([small, 1, 1, 1, 1, 1.0])
    values, vectors = Laplacian(chain, mass).eigenbasis(6)
    assert np.all(np.diff(values) > 0) and values[0] == 0
    rows, cols = sp.triu(chain, k=1).nonzero()
    weights = -chain[rows, cols].A1
    energy = ((vectors[rows] - vectors[cols]) ** 2 * weights[:, None]).sum(axis=0)
    quotient = energy / (mass @ vectors**2)
    np.testing.assert_allclose(quotient[1:], values[1:], rtol=1e-8)
    top = scipy.linalg.eigh(chain.toarray(), np.diag(mass), eigvals_only=True)[-1]
    assert values[-1] == pytest.approx(top, rel=1e-10)
    # Fewer pairs are the leading ones of all: where each comes from is decided
    # against the largest eigenvalue of the operator, not of those asked for (masses
    # spread over 12 orders on a chain of 50).
    spread = 10.0 ** np.random.default_rng(0).uniform(-12, 0, 50)
    graded = Laplacian(path_laplacian(50).stiffness, spread)
    every = graded.eigenbasis(50)[0]
    for k in (30, 40):
        np.testing.assert_allclose(
            Laplacian(graded.stiffness, graded.mass).eigenbasis(k)[0], every[:k], rtol=2e-9)


def test_accepts_libigl_style_input():
    W = -path_laplacian(4).stiffness  # libigl's negative semidefinite sign
    with pytest.raises(ValueError, match="positive semidefinite"):
        Laplacian(W, np.ones(4))
    lap = Laplacian(-W, sp.diags(np.full(4, 0.25)))
    np.testing.assert_array_equal(lap.mass, np.full(4, 0.25))
    assert "n_vertices=4" in repr(lap) and "area=1" in repr(lap)


def test_the_trace_of_the_pseudo_inverse_is_the_operators_alone():
    # Past 1000 vertices trace(L^+) is estimated (leading pairs and a Hutchinson
    # estimate of the rest): within the guide's 0.4% of the dense trace on a round
    # sphere, whose repeated eigenvalues the deflation cuts, and the same bits
    # whether or not a larger eigenbasis was computed before.
    from skrpca import cotangent_laplacian
    from skrpca.datasets import make_icosphere

    V, F = make_icosphere(4)
    fresh = cotangent_laplacian((V, F))
    inv_sqrt = 1 / np.sqrt(fresh.mass)
    dense = fresh.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    values = scipy.linalg.eigvalsh(dense)[1:]
    exact = np.sum(1 / values)
    estimate = fresh._pinv_trace()
    assert abs(estimate - exact) < 4e-3 * exact
    used = cotangent_laplacian((V, F))
    used.eigenbasis(40)
    assert used._pinv_trace() == estimate


def test_a_cloud_of_cells_eleven_orders_apart_has_its_first_eigenvalue_exact():
    # Forty points on a line and one a billionth off it: the cells span eleven
    # orders of magnitude. The smallest nonzero eigenvalue of the dense
    # A^-1/2 W A^-1/2 came out at or below 0; from the factorization of W it is
    # 1.3e-9, as numpy's dense inverse of the operator says, and a fit is finite.
    from skrpca import knn_laplacian

    points = np.r_[np.c_[np.linspace(0, 1, 40), np.zeros(40), np.zeros(40)],
                   [[0.5, 0.0, 1e-9]]]
    laplacian = knn_laplacian(points)
    root = np.sqrt(laplacian.mass)
    L = laplacian.stiffness.toarray() / root[:, None] / root[None, :]
    constant = root / np.linalg.norm(root)
    pinv = np.linalg.inv(L + np.outer(constant, constant)) - np.outer(constant, constant)
    expected = 1 / np.linalg.eigvalsh(0.5 * (pinv + pinv.T))[-1]
    np.testing.assert_allclose(laplacian._lambda_1(), expected, rtol=1e-4)
    X = np.random.default_rng(0).normal(size=(6, 41))
    model = RegularizedPCA(3, mu=1.0, laplacian=laplacian).fit(X)
    assert np.all(np.isfinite(model.components_)) and model.prior_scale_ > 0


def test_a_first_eigenvalue_that_rounding_makes_nonpositive_is_refused(monkeypatch):
    # Should rounding ever give a nonpositive first eigenvalue, the prior of a fit
    # would be indefinite: refused, naming the operator.
    from skrpca import _laplacian

    monkeypatch.setattr(_laplacian, "dense_pinv", lambda laplacian: -np.eye(
        laplacian.n_vertices))
    X = np.random.default_rng(0).normal(size=(6, 12))
    with pytest.raises(ValueError, match="numerically degenerate .its masses span a ratio"):
        RegularizedPCA(3, mu=1.0, laplacian=path_laplacian(12)).fit(X)


@pytest.mark.parametrize("n", [3, 6, 50, 700, 1500])
def test_a_stiffness_with_another_null_direction_is_refused(n):
    # Two chains joined by four edges of signs that cancel on the difference of their
    # indicators: connected, zero row sums, PSD, and yet W (1_A - 1_B) = 0. Whether the
    # pinned factorization fails on it is a matter of rounding; lambda_1 then is W's
    # rounding, and that is refused whatever n. (n = 3: a triangle of weights 1, 1, -1/2.)
    if n == 3:
        W = sp.csr_matrix(np.array([[0.5, -1, 0.5], [-1, 2, -1], [0.5, -1, 0.5]]))
    else:
        half = n // 2
        chain = path_laplacian(half).stiffness
        W = sp.block_diag([chain, chain]).tolil()
        for i, j, w in [(0, half, 1.0), (0, half + 1, -1.0), (1, half, -1.0),
                        (1, half + 1, 1.0)]:
            W[i, j] = W[j, i] = -w
        W = W.tocsr()
        assert abs(W @ np.r_[np.ones(half), -np.ones(half)]).max() < 1e-12
    assert np.linalg.eigvalsh(W.toarray()).min() > -1e-12  # PSD
    laplacian = Laplacian(W, np.ones(W.shape[0]))
    assert laplacian.n_connected_components == 1
    with pytest.raises(ValueError, match="not positive semidefinite with the locally"):
        laplacian._lambda_1()


def test_lambda_1_of_a_finely_graded_mesh_is_exact_to_rounding():
    # A flat 8 x 8 grid whose spacing grows 1e6 times across it (masses over a ratio
    # of 1e12): the smallest eigenvalues of the dense A^-1/2 W A^-1/2 are only
    # exact to rounding relative to its largest (lambda_1 was 4e-5 off). Against
    # 1 / the largest eigenvalue of its pseudo-inverse by numpy's dense inverse.
    from skrpca import cotangent_laplacian

    n = 8
    x = np.concatenate([[0.0], np.geomspace(1e-6, 1.0, n - 1)])
    X, Y = np.meshgrid(x, x)
    V = np.c_[X.ravel(), Y.ravel(), np.zeros(n * n)]
    F = [[j * n + i, j * n + i + 1, (j + 1) * n + i + 1] for j in range(n - 1)
         for i in range(n - 1)]
    F += [[j * n + i, (j + 1) * n + i + 1, (j + 1) * n + i] for j in range(n - 1)
          for i in range(n - 1)]
    lap = cotangent_laplacian((V, np.array(F)), mollify=0.0)
    root = np.sqrt(lap.mass)
    L = lap.stiffness.toarray() / root[:, None] / root[None, :]
    constant = root / np.linalg.norm(root)
    pinv = np.linalg.inv(L + np.outer(constant, constant)) - np.outer(constant, constant)
    inverse = np.linalg.eigvalsh(0.5 * (pinv + pinv.T))[::-1][:3]
    np.testing.assert_allclose(lap._lambda_1(), 1 / inverse[0], rtol=1e-9)
    values, vectors = lap.eigenbasis(4)
    np.testing.assert_allclose(values[1:], 1 / inverse, rtol=1e-9)
    np.testing.assert_allclose(vectors.T @ (lap.mass[:, None] * vectors), np.eye(4),
                               atol=1e-9)
