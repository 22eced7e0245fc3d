"""Fits and transforms of X read by blocks of rows: Dask arrays, memory maps, and
in-memory arrays past the rows a fit holds, against the in-memory fit."""

import tracemalloc

import numpy as np
import pytest

from skrpca import RegularizedPCA, _data
from skrpca._laplacian import path_laplacian

da = pytest.importorskip("dask.array")
dask = pytest.importorskip("dask")


def low_rank(n_samples=1500, n_features=300, rank=8, seed=0, offset=3.0):
    rng = np.random.default_rng(seed)
    scales = np.geomspace(10.0, 1.0, rank)
    return (rng.normal(size=(n_samples, rank)) * scales) @ rng.normal(
        size=(rank, n_features)) + offset


def known_spectrum(n_samples, n_features, spectrum, seed):
    """Rows whose covariance has exactly the eigenvalues ``spectrum`` (no centering)."""
    rng = np.random.default_rng(seed)
    U = np.linalg.qr(rng.normal(size=(n_samples, n_features)))[0]
    V = np.linalg.qr(rng.normal(size=(n_features, n_features)))[0]
    return (U * np.sqrt(spectrum * (n_samples - 1))) @ V.T


def assert_same_fit(model, reference, rtol=1e-8):
    np.testing.assert_allclose(model.explained_variance_, reference.explained_variance_,
                               rtol=rtol, atol=rtol * reference.explained_variance_[0])
    np.testing.assert_allclose(model.mean_, reference.mean_, rtol=rtol, atol=rtol)
    # The projections P P^T A, which do not depend on how a tied basis is rotated.
    mass = reference.laplacian_.mass
    project = [m.components_.T @ (m.components_ * mass) for m in (model, reference)]
    np.testing.assert_allclose(project[0], project[1], atol=rtol * 10)


@pytest.mark.parametrize("mu", [0.0, 0.1])
@pytest.mark.parametrize("method", ["range", "gram"])
def test_dask_fit_equals_numpy_fit_when_the_rank_fits(mu, method, monkeypatch):
    X = low_rank()
    reference = RegularizedPCA(5, mu=mu, random_state=0).fit(X)
    monkeypatch.setattr(_data, "choose_reduction", lambda *shape: method)
    model = RegularizedPCA(5, mu=mu, random_state=0).fit(da.from_array(X, chunks=(700, -1)))
    assert_same_fit(model, reference)
    assert model.left_out_variance_ == pytest.approx(0.0, abs=1e-10 * model.prior_scale_)
    np.testing.assert_allclose(model.explained_variance_ratio_,
                               reference.explained_variance_ratio_, rtol=1e-8)
    assert model.noise_variance_ == pytest.approx(reference.noise_variance_, rel=1e-8)


def test_the_gram_pass_is_exact_at_any_rank(monkeypatch):
    X = np.random.default_rng(3).normal(size=(2000, 60))
    laplacian = path_laplacian(60)
    reference = RegularizedPCA(10, mu=0.05, laplacian=laplacian, random_state=0).fit(X)
    monkeypatch.setattr(_data, "holds_rows", lambda *shape: False)
    assert _data.choose_reduction(2000, 60, _data.sketch_sizes(2000, 60, 10)[1]) == "gram"
    model = RegularizedPCA(10, mu=0.05, laplacian=laplacian, random_state=0).fit(X)
    assert_same_fit(model, reference)
    assert model.left_out_variance_ == 0.0


@pytest.mark.parametrize("decay", [0.85, 0.9])
def test_left_out_estimate_is_within_ten_percent(decay):
    n_features = 400
    spectrum = decay ** np.arange(n_features)
    X = known_spectrum(3000, n_features, spectrum, seed=4)
    model = RegularizedPCA(5, mu=0.0, center=False, random_state=1).fit(
        da.from_array(X, chunks=(600, -1)))
    rank, _ = _data.sketch_sizes(3000, n_features, 5)
    # The (rank + 1)-th eigenvalue of the covariance is the largest one left out.
    assert model.left_out_variance_ == pytest.approx(spectrum[rank], rel=0.1)
    np.testing.assert_allclose(model.explained_variance_, spectrum[:5], rtol=1e-3)


def counting_array(X, chunk_rows, calls):
    """``X`` as a Dask array whose blocks count their reads in ``calls``."""

    def read(start, stop):
        calls.append(start)
        return X[start:stop]

    starts = range(0, X.shape[0], chunk_rows)
    return da.concatenate([
        da.from_delayed(dask.delayed(read)(s, min(s + chunk_rows, X.shape[0])),
                        shape=(min(s + chunk_rows, X.shape[0]) - s, X.shape[1]),
                        dtype=X.dtype) for s in starts]), len(starts)


@pytest.mark.parametrize(("center", "method", "passes"),
                         [(True, "range", 4), (False, "range", 3),
                          (True, "gram", 2), (False, "gram", 1)])
def test_passes_over_the_data(center, method, passes):
    X = low_rank(1200, 300)
    calls = []
    dX, n_blocks = counting_array(X, 250, calls)
    rows = _data.RowBlocks(dX)
    term = _data.reduce_rows(rows, np.ones(300), center, 5, np.random.RandomState(0),
                             method=method)
    assert term.passes == passes
    assert len(calls) == passes * n_blocks


def test_transform_of_a_dask_array_is_lazy_and_equal_to_numpy():
    X = low_rank(1600, 200)
    model = RegularizedPCA(6, mu=0.1, random_state=0).fit(X)
    calls = []
    dX, _ = counting_array(X, 400, calls)
    Z = model.transform(dX)
    scores = model.score_samples(dX)
    assert isinstance(Z, da.Array) and isinstance(scores, da.Array)
    assert calls == []  # nothing read until computed
    assert Z.shape == (1600, 6) and Z.chunks[0] == dX.chunks[0]
    np.testing.assert_allclose(Z.compute(), model.transform(X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(scores.compute(), model.score_samples(X), rtol=1e-12)
    back = model.inverse_transform(da.from_array(model.transform(X), chunks=(500, -1)))
    assert isinstance(back, da.Array)
    np.testing.assert_allclose(back.compute(), model.inverse_transform(model.transform(X)),
                               rtol=1e-12)
    Zf = model.fit_transform(da.from_array(X, chunks=(400, -1)))
    assert isinstance(Zf, da.Array)
    # The model fitted by fit_transform transforms as its own transform does.
    np.testing.assert_allclose(Zf.compute(), model.transform(X), rtol=1e-12, atol=1e-12)


def test_lazy_outputs_are_those_of_the_model_when_they_were_asked_for():
    X = low_rank(800, 120)
    model = RegularizedPCA(4, mu=0.1, random_state=0).fit(X)
    expected = model.transform(X)
    Z = model.transform(da.from_array(X, chunks=(200, -1)))
    model.set_params(n_components=6).fit(X[::-1] * 2.0)  # a new fit before compute()
    assert Z.compute().shape == (800, 4)
    np.testing.assert_allclose(Z.compute(), expected, rtol=1e-12, atol=1e-12)


def test_a_dask_array_with_an_empty_block_of_rows():
    # Rows filtered by a mask leave blocks of no rows.
    X = low_rank(600, 80)
    dX = da.from_array(X, chunks=(200, -1))
    kept = dX[da.from_array(np.arange(600) // 200 != 1, chunks=200)]
    kept.compute_chunk_sizes()
    assert 0 in kept.chunks[0]
    for center in (True, False):
        model = RegularizedPCA(4, mu=0.1, center=center, random_state=0).fit(kept)
        reference = RegularizedPCA(4, mu=0.1, center=center, random_state=0).fit(
            X[np.arange(600) // 200 != 1])
        assert_same_fit(model, reference)


def test_complete_of_a_dask_array():
    X = low_rank(600, 80)
    model = RegularizedPCA(5, mu=0.1, random_state=0).fit(X)
    holes = X.copy()
    holes[np.random.default_rng(5).random(holes.shape) < 0.2] = np.nan
    dX = da.from_array(holes, chunks=(150, -1))
    completed, std = model.complete(dX, return_std=True)
    assert isinstance(completed, da.Array) and isinstance(std, da.Array)
    expected, expected_std = model.complete(holes, return_std=True)
    np.testing.assert_allclose(completed.compute(), expected, rtol=1e-12)
    np.testing.assert_allclose(std.compute(), expected_std, rtol=1e-12)


def test_chunks_along_the_columns_are_merged():
    X = low_rank(1500, 200)
    by_rows = RegularizedPCA(4, mu=0.1, random_state=0).fit(da.from_array(X, chunks=(500, -1)))
    by_both = RegularizedPCA(4, mu=0.1, random_state=0).fit(da.from_array(X, chunks=(500, 64)))
    assert_same_fit(by_both, by_rows, rtol=1e-12)
    Z = by_both.transform(da.from_array(X, chunks=(300, 50)))
    assert Z.chunks == ((300,) * 5, (4,))


def test_memory_map_float32_is_read_by_blocks(tmp_path, monkeypatch):
    monkeypatch.setattr(_data, "ROW_BLOCK_BYTES", 1 << 20)  # blocks of 1 MiB
    X = low_rank(4000, 300, rank=12).astype(np.float32)
    X += np.random.default_rng(2).normal(scale=1e-2, size=X.shape).astype(np.float32)
    path = tmp_path / "bank.npy"
    np.save(path, X)
    mapped = np.load(path, mmap_mode="r")
    reference = RegularizedPCA(10, mu=0.0, random_state=0).fit(X.astype(np.float64))
    tracemalloc.start()
    model = RegularizedPCA(10, mu=0.0, random_state=0).fit(mapped)
    Z = model.transform(mapped)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < X.nbytes  # a whole float64 copy would take twice the file
    np.testing.assert_allclose(model.explained_variance_, reference.explained_variance_,
                               rtol=1e-4)
    assert type(Z) is np.ndarray and Z.dtype == np.float32
    np.testing.assert_allclose(Z, model.transform(X), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("dtype", [np.int32, np.int64, np.uint8])
@pytest.mark.parametrize("center", [True, False])
def test_integer_memory_maps_and_dask_arrays_fit_as_in_memory(tmp_path, dtype, center):
    X = np.rint(low_rank(600, 120, rank=6, offset=40.0)).clip(0, 255).astype(dtype)
    path = tmp_path / "counts.npy"
    np.save(path, X)
    reference = RegularizedPCA(5, mu=0.01, center=center, random_state=0).fit(X)
    for out_of_core in (np.load(path, mmap_mode="r"), da.from_array(X, chunks=(200, -1))):
        model = RegularizedPCA(5, mu=0.01, center=center, random_state=0).fit(out_of_core)
        assert_same_fit(model, reference)


def test_large_in_memory_arrays_are_read_by_blocks(monkeypatch):
    X = low_rank(4000, 300, rank=12).astype(np.float32)
    model = RegularizedPCA(10, mu=0.01, random_state=0).fit(X)
    whole = (model.transform(X), model.score_samples(X))
    monkeypatch.setattr(_data, "ROW_BLOCK_BYTES", 1 << 18)  # blocks of 256 KiB
    monkeypatch.setattr(_data, "IN_MEMORY_BLOCKS_BYTES", 1 << 20)  # past 1 MiB
    tracemalloc.start()
    Z = model.transform(X)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # X is 4.8 MB: a float64 copy of it alone would take 9.6 MB.
    assert peak < X.nbytes
    assert Z.dtype == np.float32
    np.testing.assert_allclose(Z, whole[0], rtol=1e-6, atol=1e-6 * np.abs(whole[0]).max())
    np.testing.assert_allclose(model.score_samples(X), whole[1], rtol=1e-10)
    np.testing.assert_allclose(model.inverse_transform(Z), model.inverse_transform(whole[0]),
                               rtol=1e-6, atol=1e-6)
    # inverse_transform's input is small and its output large: it too goes by blocks.
    reference = (Z.astype(np.float64) @ model.components_ + model.mean_).astype(np.float32)
    tracemalloc.start()
    back = model.inverse_transform(Z)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert back.dtype == np.float32 and peak < 1.5 * back.nbytes  # float64 whole: 3x
    np.testing.assert_allclose(back, reference, rtol=1e-6, atol=1e-6 * np.abs(reference).max())


def test_in_memory_rows_past_the_rule_are_reduced(monkeypatch):
    X = low_rank(1500, 300)
    reference = RegularizedPCA(6, mu=0.02, random_state=0).fit(X)
    monkeypatch.setattr(_data, "holds_rows", lambda *shape: False)
    model = RegularizedPCA(6, mu=0.02, random_state=0).fit(X)
    assert_same_fit(model, reference)


def test_the_rule_for_rows():
    # The start block and its image under L^+ in float64 within the 1 GiB of a basis.
    assert _data.holds_rows(2**26 // 1000, 1000)
    assert not _data.holds_rows(2**26 // 1000 + 1, 1000)


def test_the_cheaper_reduction_is_chosen():
    assert _data.choose_reduction(20_000, 200, 100) == "gram"
    assert _data.choose_reduction(20_000, 40_962, 100) == "range"
    assert _data.choose_reduction(20_000, 50, 60) == "gram"  # the sketch spans the columns


@pytest.mark.parametrize("center", [True, False])
@pytest.mark.parametrize("method", ["range", "gram"])
def test_units_out_of_core_as_in_memory(center, method, monkeypatch):
    X = low_rank(600, 80, rank=6)
    monkeypatch.setattr(_data, "choose_reduction", lambda *shape: method)
    reference = RegularizedPCA(5, mu=0.1, center=center, random_state=0).fit(X)
    for c in (1e-150, 1e-3, 1e150):  # the first and last past 2**450: products rescaled
        model = RegularizedPCA(5, mu=0.1, center=center, random_state=0).fit(
            da.from_array(X * c, chunks=(250, -1)))
        np.testing.assert_allclose(model.explained_variance_ / c**2,
                                   reference.explained_variance_, rtol=1e-8)
        np.testing.assert_allclose(model.mean_ / c, reference.mean_, rtol=1e-10, atol=1e-12)
        assert model.prior_scale_ / c**2 == pytest.approx(reference.prior_scale_, rel=1e-8)
        mass = reference.laplacian_.mass
        np.testing.assert_allclose(model.components_.T @ (model.components_ * mass),
                                   reference.components_.T @ (reference.components_ * mass),
                                   atol=1e-8)
    # Where the variance itself is outside float64, the error of the in-memory fit.
    for c in (1e-170, 1e160):
        with pytest.raises(ValueError, match="variance of X .* outside the range of float64"):
            RegularizedPCA(5, mu=0.1, center=center).fit(X * c)
        with pytest.raises(ValueError, match="variance of X .* outside the range of float64"):
            RegularizedPCA(5, mu=0.1, center=center).fit(da.from_array(X * c, chunks=(250, -1)))


@pytest.mark.parametrize("method", ["range", "gram"])
def test_identical_rows_out_of_core_have_no_variance(method, monkeypatch):
    # An offset, and more rows than a mean summed row by row can take without rounding.
    row = 1e3 + np.sin(np.linspace(0, 3, 80))
    X = np.repeat(row[np.newaxis], 3000, axis=0)
    assert np.abs(X - X.mean(axis=0)).max() > 64 * np.spacing(X.max())
    monkeypatch.setattr(_data, "choose_reduction", lambda *shape: method)
    one = RegularizedPCA(6, mu=0.1, random_state=0).fit(row[np.newaxis])
    for data in (X, da.from_array(X, chunks=(700, -1))):
        model = RegularizedPCA(6, mu=0.1, random_state=0).fit(data)
        assert model.prior_scale_ == one.prior_scale_
        np.testing.assert_allclose(model.explained_variance_, one.explained_variance_,
                                   rtol=1e-10)
        assert np.all(model.explained_variance_ratio_ == 0)
    # Rows that differ, if by no more than a mean of 3,000 rows can round (2,000 ulps of
    # the offset), are not identical: their variance is data.
    X[::2] += 2000 * np.spacing(X[::2])
    model = RegularizedPCA(6, mu=0.1, random_state=0).fit(da.from_array(X, chunks=(700, -1)))
    assert model.explained_variance_ratio_[0] > 0.9


@pytest.mark.parametrize("method", ["range", "gram"])
def test_a_large_offset_in_one_column_out_of_core(method, monkeypatch):
    # The rounding of each column's mean is bounded by its own entries, out of core as
    # in memory: 1e15 added to one of 80 columns leaves the others' variance.
    X = low_rank(600, 80, offset=0.0)
    shifted = X.copy()
    shifted[:, 0] += 1e15
    monkeypatch.setattr(_data, "choose_reduction", lambda *shape: method)
    plain = RegularizedPCA(5, mu=0.1, random_state=0).fit(X)
    model = RegularizedPCA(5, mu=0.1, random_state=0).fit(
        da.from_array(shifted, chunks=(150, -1)))
    np.testing.assert_allclose(model.explained_variance_, plain.explained_variance_,
                               rtol=1e-3)


@pytest.mark.parametrize("method", ["range", "gram"])
def test_blocks_on_both_sides_of_the_safe_range_out_of_core(method, monkeypatch):
    # center=False: one block of rows in range, the next just past it (its largest entry
    # below 2**-451), while all of them together are in range. Every block counts: the
    # fit is that of the same rows 2**450 times larger, in range, scaled back.
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 60)) @ rng.normal(size=(60, 60))
    X *= 0.75 / np.abs(X).max()
    X[:200] *= 2.0**-450
    X[200:] *= 2.0**-451
    monkeypatch.setattr(_data, "choose_reduction", lambda *shape: method)
    kwargs = {"n_components": 5, "mu": 0.0, "center": False, "random_state": 0}
    model = RegularizedPCA(**kwargs).fit(da.from_array(X, chunks=(200, -1)))
    larger = RegularizedPCA(**kwargs).fit(da.from_array(X * 2.0**450, chunks=(200, -1)))
    np.testing.assert_allclose(model.explained_variance_,
                               larger.explained_variance_ * 2.0**-900, rtol=1e-12)
    if method == "gram":  # exact at any rank: the in-memory fit's
        np.testing.assert_allclose(model.explained_variance_,
                                   RegularizedPCA(**kwargs).fit(X).explained_variance_,
                                   rtol=1e-10)


def test_bad_input_is_named():
    model = RegularizedPCA(2)
    bad = da.from_array(np.array([[1.0, np.nan, 3.0], [4.0, 5.0, 6.0], [1.0, 1.0, 1.0]]),
                        chunks=(2, -1))
    with pytest.raises(ValueError, match="NaN or infinity"):
        model.fit(bad)
    with pytest.raises(ValueError, match="NaN or infinity"):
        RegularizedPCA(2, center=False).fit(bad)
    with pytest.raises(ValueError, match="2D array"):
        model.fit(da.zeros((3, 3, 3), chunks=2))
    with pytest.raises(TypeError, match="dtype complex128"):
        model.fit(da.zeros((3, 3), dtype=complex, chunks=2))
    unknown = da.from_array(np.ones((6, 3)), chunks=(2, -1))
    unknown = unknown[unknown[:, 0] > 0]
    with pytest.raises(ValueError, match="compute_chunk_sizes"):
        model.fit(unknown)
    fitted = RegularizedPCA(2).fit(low_rank(20, 5, rank=3))
    with pytest.raises(ValueError, match="features"):
        fitted.transform(da.ones((4, 6), chunks=2))


@pytest.mark.slow
def test_fit_and_transform_on_a_local_cluster():
    distributed = pytest.importorskip("distributed")
    X = low_rank()
    reference = RegularizedPCA(5, mu=0.1, random_state=0).fit(X)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dX = da.from_array(X, chunks=(500, -1))
        model = RegularizedPCA(5, mu=0.1, random_state=0).fit(dX)
        Z = model.transform(dX).compute()
        assert len(client.scheduler_info()["workers"]) == 2
    assert_same_fit(model, reference)
    np.testing.assert_allclose(Z, reference.transform(X), rtol=1e-7, atol=1e-9)


def test_missing_entries_out_of_core_point_to_complete(tmp_path):
    X = low_rank(300, 50)
    X[7, 3] = np.nan
    np.save(tmp_path / "holes.npy", X)
    for out_of_core in (np.load(tmp_path / "holes.npy", mmap_mode="r"),
                        da.from_array(X, chunks=(100, -1))):
        with pytest.raises(ValueError, match=r"contains NaN or infinity.*complete\(X\)"):
            RegularizedPCA(3).fit(out_of_core)
