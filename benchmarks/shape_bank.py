"""A shape bank larger than memory: fits on a memory map and on a Dask cluster.

The bank is synthetic: ``--rows`` smooth radial deformations of an icosphere
of ``10 * 4**level + 2`` vertices, each row ``1 + sum_k z_k phi_k + noise``
with ``--rank`` Gaussian bumps (widths 0.6) made orthonormal in the ``A``
inner product as ``phi_k``, ``z_k ~ N(0, s_k^2)``
with ``s_k`` from 1 down to 0.1, and white noise of standard deviation
``--noise``. It is written block by block to an ``.npy`` file in float32 and
never held whole in memory (except for the in-memory float64 reference,
which is skipped past ``--max-in-memory`` bytes).

Rows of the table, each fitted for ``--components`` components:

- ``in memory``: ``RegularizedPCA`` on the first ``--head`` rows as an
  in-memory float32 and float64 array (traced peak of each);
- ``memmap``: ``RegularizedPCA`` on ``np.load(path, mmap_mode="r")``, at
  ``mu = 0`` and ``mu = --mu``, in this process (traced peak);
- ``dask, threads``: the same on ``dask.array.from_array`` of the memory map,
  on Dask's threaded scheduler in this process (traced peak);
- ``IncrementalPCA``: :class:`sklearn.decomposition.IncrementalPCA` by
  ``partial_fit`` over blocks of the memory map (traced peak);
- ``cluster``: on a ``LocalCluster`` of ``--workers`` worker processes with
  ``--memory-limit`` each, a Dask array whose tasks read blocks of rows from
  the file: ``RegularizedPCA`` at ``mu = 0`` and ``mu = --mu``, and
  :class:`dask_ml.decomposition.PCA` (``svd_solver="randomized"``,
  ``iterated_power=1``). Peak memory is the busiest worker's peak resident
  set size (sampled every 20 ms during the fit), passes are the reads of
  each block counted in the task stream.

At ``mu = 0`` the estimator is PCA in the ``A`` inner product, so the
baselines are given ``X * sqrt(mass)`` (lazily, or block by block) and the
explained variances compare like with like. ``rel. error`` is the largest
relative difference of the explained variances from the in-memory float64
fit of all rows (or, where it is skipped, from ``dask-ml``'s).

Usage::

    python benchmarks/shape_bank.py --rows 20000 --level 4         # 20,000 x 2,562
    python benchmarks/shape_bank.py --rows 60000 --level 6 --skip-in-process  # 9.8 GB
"""

import argparse
import os
import tempfile
import time
import tracemalloc

import numpy as np

from skrpca import RegularizedPCA, cotangent_laplacian
from skrpca.datasets import make_icosphere


def write_bank(path, n_rows, vertices, mass, rank, noise, seed=0, block=1000):
    """The synthetic bank as a float32 ``.npy``, written by blocks of rows."""
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(rank, 3))
    centers /= np.linalg.norm(centers, axis=1, keepdims=True)
    distance2 = ((vertices[None] - centers[:, None]) ** 2).sum(axis=2)
    bumps = np.exp(-distance2 / (2 * 0.6**2))  # (rank, n_vertices), smooth
    # Orthonormal in the A inner product, so that the spectrum is scales**2 plus noise
    sqrt_mass = np.sqrt(mass)
    bumps = np.linalg.qr((bumps * sqrt_mass).T)[0].T / sqrt_mass
    scales = np.geomspace(1.0, 0.1, rank)
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32,
                                    shape=(n_rows, len(vertices)))
    for start in range(0, n_rows, block):
        stop = min(start + block, n_rows)
        z = rng.normal(size=(stop - start, rank)) * scales
        rows = 1.0 + z @ bumps + noise * rng.normal(size=(stop - start, len(vertices)))
        out[start:stop] = rows
    out.flush()
    del out


def read_rows(path, start, stop):
    """Rows ``start:stop`` of an ``.npy`` file, read (not mapped) into memory."""
    with open(path, "rb") as handle:
        version = np.lib.format.read_magic(handle)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read_header(handle)
        handle.seek(handle.tell() + start * shape[1] * dtype.itemsize)
        return np.fromfile(handle, dtype=dtype, count=(stop - start) * shape[1]).reshape(
            stop - start, shape[1])


def dask_from_file(path, chunk_rows):
    import dask
    import dask.array as da

    shape = np.load(path, mmap_mode="r").shape
    blocks = []
    for start in range(0, shape[0], chunk_rows):
        stop = min(start + chunk_rows, shape[0])
        blocks.append(da.from_delayed(dask.delayed(read_rows)(path, start, stop),
                                      shape=(stop - start, shape[1]), dtype=np.float32))
    return da.concatenate(blocks)


def traced(function):
    """``(result, seconds, peak traced bytes)`` of ``function()``."""
    tracemalloc.start()
    tic = time.perf_counter()
    result = function()
    seconds = time.perf_counter() - tic
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return result, seconds, peak


def rel_error(values, reference):
    if reference is None:
        return float("nan")
    n = min(len(values), len(reference))
    return float(np.max(np.abs(np.asarray(values[:n]) - reference[:n]) / reference[:n]))


def incremental_pca(mapped, sqrt_mass, n_components, block):
    from sklearn.decomposition import IncrementalPCA

    model = IncrementalPCA(n_components=n_components)
    for start in range(0, mapped.shape[0], block):
        # partial_fit needs at least n_components rows: the last block joins the previous
        stop = mapped.shape[0] if mapped.shape[0] - start < 2 * block else start + block
        model.partial_fit(np.asarray(mapped[start:stop], dtype=np.float64) * sqrt_mass)
        if stop == mapped.shape[0]:
            break
    return model


def _start_sampling(dask_worker):
    """On a worker: sample its resident set size every 20 ms in a thread."""
    import threading

    import psutil

    process, state = psutil.Process(), {"peak": 0, "run": True}

    def sample():
        while state["run"]:
            state["peak"] = max(state["peak"], process.memory_info().rss)
            time.sleep(0.02)

    dask_worker.peak_sampling = state
    threading.Thread(target=sample, daemon=True).start()


def _stop_sampling(dask_worker):
    state = dask_worker.peak_sampling
    state["run"] = False
    return state["peak"]


def on_cluster(client, function, n_blocks):
    """``(result, seconds, passes, peak resident bytes of the busiest worker)``."""
    from distributed import get_task_stream

    client.run(_start_sampling)
    with get_task_stream(client) as stream:
        tic = time.perf_counter()
        result = function()
        seconds = time.perf_counter() - tic
    peak = max(client.run(_stop_sampling).values())
    reads = sum(1 for task in stream.data if "read_rows" in str(task["key"]))
    return result, seconds, reads / n_blocks, peak


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=20_000)
    parser.add_argument("--level", type=int, default=4)
    parser.add_argument("--rank", type=int, default=40)
    parser.add_argument("--noise", type=float, default=1e-3)
    parser.add_argument("--components", type=int, default=40)
    parser.add_argument("--mu", type=float, default=0.01)
    parser.add_argument("--head", type=int, default=1000)
    parser.add_argument("--chunk-rows", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--memory-limit", default="2GB")
    parser.add_argument("--max-in-memory", type=float, default=2e9,
                        help="largest float64 copy of the bank for the reference fit")
    parser.add_argument("--dir", default=None, help="where the .npy goes (a temporary dir)")
    parser.add_argument("--skip-in-process", action="store_true")
    parser.add_argument("--skip-cluster", action="store_true")
    parser.add_argument("--skip-incremental", action="store_true")
    parser.add_argument("--skip-dask-threads", action="store_true",
                        help="skip the fit on Dask's threaded scheduler in this process")
    args = parser.parse_args()

    vertices, faces = make_icosphere(args.level)
    laplacian = cotangent_laplacian((vertices, faces))
    sqrt_mass = np.sqrt(laplacian.mass)
    n_features = len(vertices)
    directory = args.dir or tempfile.mkdtemp(prefix="shape_bank_")
    path = os.path.join(directory, f"bank_{args.rows}x{n_features}.npy")
    if not os.path.exists(path):
        tic = time.perf_counter()
        write_bank(path, args.rows, vertices, laplacian.mass, args.rank, args.noise)
        print(f"wrote {path} in {time.perf_counter() - tic:.1f} s")
    size = os.path.getsize(path)
    print(f"bank: {args.rows} rows x {n_features} vertices, float32, {size / 1e9:.2f} GB; "
          f"{args.components} components, mu = 0 and {args.mu}, {os.cpu_count()} cores")

    def model(mu):
        return RegularizedPCA(args.components, mu=mu, laplacian=laplacian, random_state=0)

    laplacian._factor(), laplacian._lambda_1()  # the operator's caches, outside the timings
    table = []

    def say(name, mu, passes, seconds, peak):
        """One fit's line, printed as soon as it is measured."""
        peak_text = "" if peak is None else f", peak {peak / 1e6:.0f} MB"
        print(f"{name}, mu = {mu:g}: {seconds:.1f} s, {passes:.3g} passes{peak_text}",
              flush=True)

    def add(row):
        """A row of the table, printed as soon as it is measured."""
        table.append(row)
        say(*row[:5])

    reference = None
    if 8 * args.rows * n_features <= args.max_in_memory and not args.skip_in_process:
        X64 = np.load(path).astype(np.float64)
        fitted, seconds, _ = traced(lambda: model(0.0).fit(X64))
        reference = fitted.explained_variance_
        add(("in memory, all rows, float64", 0.0, fitted._data_passes, seconds, None, 0.0,
             fitted.left_out_variance_))
        del X64

    if not args.skip_in_process:
        head = np.load(path, mmap_mode="r")[:args.head]
        for dtype in (np.float32, np.float64):
            Xh = np.array(head, dtype=dtype)
            fitted, seconds, peak = traced(lambda: model(0.0).fit(Xh))
            add((f"in memory, first {args.head}, {np.dtype(dtype).name}", 0.0,
                 fitted._data_passes, seconds, peak, float("nan"), fitted.left_out_variance_))
        mapped = np.load(path, mmap_mode="r")
        for mu in (0.0, args.mu):
            fitted, seconds, peak = traced(lambda: model(mu).fit(mapped))
            add(("memmap", mu, fitted._data_passes, seconds, peak,
                 rel_error(fitted.explained_variance_, reference) if mu == 0 else
                 float("nan"), fitted.left_out_variance_))
    if not (args.skip_in_process or args.skip_dask_threads):
        import dask.array as da

        dX = da.from_array(mapped, chunks=(args.chunk_rows, -1))
        with __import__("dask").config.set(scheduler="threads"):
            fitted, seconds, peak = traced(lambda: model(0.0).fit(dX))
            add(("dask, threads", 0.0, fitted._data_passes, seconds, peak,
                 rel_error(fitted.explained_variance_, reference),
                 fitted.left_out_variance_))
            Z = fitted.transform(dX)
            same = np.allclose(Z.compute(), fitted.transform(np.asarray(mapped)), rtol=1e-5,
                               atol=1e-5 * float(np.abs(Z[:10].compute()).max()))
            print(f"transform of the Dask array: {type(Z).__module__}.{type(Z).__name__}, "
                  f"equal to numpy's: {same}")
    if not (args.skip_in_process or args.skip_incremental):
        fitted, seconds, peak = traced(
            lambda: incremental_pca(mapped, sqrt_mass, args.components, args.chunk_rows))
        add(("IncrementalPCA, memmap", 0.0, 1, seconds, peak,
             rel_error(fitted.explained_variance_, reference), float("nan")))

    if not args.skip_cluster:
        from dask_ml.decomposition import PCA
        from distributed import Client, LocalCluster

        n_blocks = -(-args.rows // args.chunk_rows)
        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                          memory_limit=args.memory_limit, host="127.0.0.1",
                          dashboard_address=None) as cluster, Client(cluster) as client:
            dX = dask_from_file(path, args.chunk_rows)
            dask_ml = None
            runs = []
            for mu in (0.0, args.mu):
                fitted, seconds, passes, peak = on_cluster(
                    client, lambda: model(mu).fit(dX), n_blocks)
                runs.append(("cluster, RegularizedPCA", mu, passes, seconds, peak,
                             fitted.explained_variance_, fitted.left_out_variance_))
                say("cluster, RegularizedPCA", mu, passes, seconds, peak)
            try:
                fitted, seconds, passes, peak = on_cluster(
                    client, lambda: PCA(args.components, svd_solver="randomized",
                                        iterated_power=1, random_state=0).fit(dX * sqrt_mass),
                    n_blocks)
            except Exception as error:  # a worker past its memory limit: KilledWorker
                print(f"dask-ml PCA failed: {type(error).__name__}: {error}", flush=True)
            else:
                dask_ml = fitted.explained_variance_
                runs.append(("cluster, dask-ml PCA", 0.0, passes, seconds, peak, dask_ml,
                             float("nan")))
                say("cluster, dask-ml PCA", 0.0, passes, seconds, peak)
            baseline = reference if reference is not None else dask_ml
            for name, mu, passes, seconds, peak, values, left in runs:
                # Printed as they were measured (their errors need dask-ml's baseline).
                table.append((name, mu, passes, seconds, peak,
                              rel_error(values, baseline) if mu == 0 else float("nan"),
                              left))
            if dask_ml is not None:
                print(f"RegularizedPCA at mu = 0 against dask-ml: "
                      f"{rel_error(runs[0][5], dask_ml):.1e} largest relative difference "
                      "of the explained variances")

    print()
    print(f"| {'fit':32} | {'mu':>5} | passes | time (s) | peak (MB) | rel. error | "
          "left out |")
    print(f"|{'-' * 34}|{'-' * 7}|--------|----------|-----------|------------|----------|")
    for name, mu, passes, seconds, peak, error, left in table:
        peak_text = "" if peak is None else f"{peak / 1e6:.0f}"
        print(f"| {name:32} | {mu:5g} | {passes:6.3g} | {seconds:8.1f} | {peak_text:>9} | "
              f"{error:10.1e} | {left:8.1e} |")
    print(f"(peak: traced in this process, or each worker's resident set for the cluster; "
          f"the file is {size / 1e6:.0f} MB)")


if __name__ == "__main__":
    main()
