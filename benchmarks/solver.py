"""Fit time of RegularizedPCA against the plain LBO eigenbasis, by mesh size.

For bumpy icospheres of 10k, 40k, 160k and 650k vertices and 30 samples
(x, y, z of 10 smooth deformations), prints one row per size:

- ``fit``: first ``RegularizedPCA(n_components=100, mu=1).fit`` on a new
  Laplacian (the automatic solver, block Lanczos at these sizes; includes
  the sparse factorization and lambda_1);
- ``refit``: a second fit with another mu on the same Laplacian (the
  factorization is cached on it);
- ``lbo``: ``scipy.sparse.linalg.eigsh(W, 100, M=A, sigma=-1e-8)``, the LBO
  basis alone, as spectral-geometry code usually computes it (SuperLU);
- ``lbo_chol``: the same ``eigsh`` shift-invert with a CHOLMOD factor of
  ``W - sigma A`` (cholespy) as ``OPinv``, and ``lbo_chol1`` the same with
  the OpenMP pools at one thread; the faster of the two ("best") is the
  fastest LBO basis measured here;
- ``alg1``: the paper's Algorithm 1, ARPACK on the sparse + low-rank
  operator with an exact pseudo-inverse by a factor-once SuperLU solve;

with the ratios of ``fit`` and ``refit`` against the SuperLU and the best LBO
basis and each run's peak resident memory; ``--repeat N`` runs every
measurement N times, interleaved, and keeps the fastest of each (timings on
the development machine vary by 10% to 25% from run to run); ``--warm`` runs
each method once on a mesh of 2,562 vertices in the same process before it is
measured, so that the process's one-off costs (loading and starting the
libraries, about 0.1 s for the fit and for the LBO basis alike at 10k
vertices) stay out of the measurement. ``--stages``
prints instead where a first fit's time goes (factorization, ``lambda_1``,
the eigen solve's operator applications, orthogonalization and Ritz checks)
beside the cost of its pieces measured alone. Every measurement runs in its
own process (so peak memory is its own), with a time limit; ``-`` marks a
run that did not finish within it.

Usage::

    python benchmarks/solver.py                      # all four sizes
    python benchmarks/solver.py --levels 5 6         # 10k and 40k only
    python benchmarks/solver.py --levels 5 --repeat 5 --methods fit refit lbo_chol lbo_chol1
    python benchmarks/solver.py --stages --levels 5 7
    python benchmarks/solver.py --plot docs/images/solver_scaling.png
"""

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np

METHODS = ["fit", "refit", "lbo", "lbo_chol", "lbo_chol1", "alg1"]


def make_problem(level, n_samples):
    from skrpca import cotangent_laplacian
    from skrpca.datasets import make_icosphere

    V, F = make_icosphere(level, bumps=0.15, random_state=0)
    laplacian = cotangent_laplacian((V, F))
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(n_samples // 3):
        bend = rng.normal(size=(3, 3)) * 0.2
        rows.append((V + np.sin(V @ bend) * 0.1).T)
    return laplacian, np.vstack(rows)[:n_samples]


def run_child(method, level, n_components, n_samples):
    """One measurement, in this process; returns seconds."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator, eigsh, splu

    from skrpca import RegularizedPCA

    laplacian, X = make_problem(level, n_samples)
    W, mass = laplacian.stiffness, laplacian.mass
    start = time.perf_counter()
    if method in ("fit", "refit"):
        model = RegularizedPCA(n_components, mu=1.0, laplacian=laplacian, center=False,
                               random_state=0).fit(X)
        if method == "refit":
            start = time.perf_counter()
            model.set_params(mu=0.1).fit(X)
    elif method == "lbo":
        eigsh(W.tocsc(), n_components, M=sp.diags(mass).tocsc(), sigma=-1e-8)
    elif method in ("lbo_chol", "lbo_chol1"):
        from cholespy import CholeskySolverD, MatrixType

        sigma = -1e-8
        shifted = (W - sigma * sp.diags(mass)).tocoo()
        solver = CholeskySolverD(shifted.shape[0], shifted.row.astype(np.int32),
                                 shifted.col.astype(np.int32), shifted.data, MatrixType.COO)

        def solve(b):
            b = np.ascontiguousarray(b, dtype=np.float64)
            x = np.empty_like(b)
            solver.solve(b, x)
            return x

        opinv = LinearOperator(W.shape, matvec=solve, dtype=np.float64)
        if method == "lbo_chol1":
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1, user_api="openmp"):
                eigsh(W.tocsc(), n_components, M=sp.diags(mass).tocsc(), sigma=sigma,
                      OPinv=opinv)
        else:
            eigsh(W.tocsc(), n_components, M=sp.diags(mass).tocsc(), sigma=sigma, OPinv=opinv)
    elif method == "alg1":
        # Algorithm 1 of the paper: a + b with a = U D^2 U^T y (low rank) and
        # b = W^+ y, here exact in the A inner product by pinning a vertex and
        # one SuperLU factorization, inside ARPACK.
        n = laplacian.n_vertices
        sqrt_mass = np.sqrt(mass)
        G = (X * sqrt_mass).T / np.sqrt(len(X) - 1)
        keep = np.ones(n, dtype=bool)
        keep[0] = False
        lu = splu(W[keep][:, keep].tocsc())
        null = sqrt_mass / np.linalg.norm(sqrt_mass)

        def pinv(y):
            y = y - null * (null @ y)
            z = np.zeros(n)
            z[keep] = lu.solve((sqrt_mass * y)[keep])
            x = sqrt_mass * z
            return x - null * (null @ x)

        op = LinearOperator((n, n), matvec=pinv, dtype=float)
        lambda_1 = 1 / eigsh(op, 1, which="LA", return_eigenvectors=False)[0]
        sigma_1 = np.linalg.eigvalsh(G.T @ G)[-1]
        t = sigma_1 * lambda_1
        hybrid = LinearOperator((n, n), matvec=lambda y: G @ (G.T @ y) + t * pinv(y),
                                dtype=float)
        eigsh(hybrid, n_components, which="LA")
    else:
        raise ValueError(method)
    return time.perf_counter() - start


def run_stages(level, n_components, n_samples):
    """Where a first fit's time goes, and the cost of its pieces alone; returns a dict."""
    import contextlib
    import io
    import re

    from skrpca import RegularizedPCA
    from skrpca._operators import one_blas_pool
    from skrpca._operators import remove_span
    from skrpca._solvers.lanczos import _MAX_LAG, lanczos_block

    laplacian, X = make_problem(level, n_samples)
    n = laplacian.n_vertices
    start = time.perf_counter()
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        RegularizedPCA(n_components, mu=1.0, laplacian=laplacian, center=False,
                       random_state=0, verbose=2).fit(X)
    fit = time.perf_counter() - start
    log = out.getvalue()

    def seconds(pattern):
        return float(re.search(pattern + r".*?: ([0-9.]+) s", log).group(1))

    found = re.search(r"\[Lanczos\] converged at (\d+) vectors in (\d+) blocks \(rounds of "
                      r"blocks: ([^)]*)\); operator ([0-9.]+) s, orthogonalization ([0-9.]+) s, "
                      r"Ritz checks ([0-9.]+) s", log)
    vectors, blocks = int(found.group(1)), int(found.group(2))
    row = {"n": n, "fit": fit, "factorization": seconds(r"\] factorization"),
           "lambda_1": seconds(r"\] lambda_1"), "eigen solve": seconds(r"eigen solve"),
           "vectors": vectors, "rounds": found.group(3), "operator": float(found.group(4)),
           "orthogonalization": float(found.group(5)), "ritz": float(found.group(6)),
           "check": float(re.search(r"check for missed pairs:.*; ([0-9.]+) s", log).group(1))}

    # The pieces alone: a sparse solve of one block's right-hand sides, a single one, and
    # the pass of a round of the longest chains against a basis as wide as the final
    # one's mean (its two products), per block.
    rng = np.random.default_rng(1)

    def best(function, repeat=3):
        times = []
        for _ in range(repeat):
            tic = time.perf_counter()
            function()
            times.append(time.perf_counter() - tic)
        return min(times)

    with one_blas_pool("numpy"):
        factor = laplacian._factor()
        width = lanczos_block(n_components)
        block = rng.standard_normal((n, width))
        row["block solve"] = best(lambda: factor.solve(block))
        single = rng.standard_normal((n, 1))
        row["single solve"] = best(lambda: factor.solve(single))
        half = max(2 * width, (vectors // 2) // width * width)
        basis = np.asfortranarray(np.linalg.qr(rng.standard_normal((n, half)))[0])
        chain = np.asfortranarray(rng.standard_normal((n, width * (_MAX_LAG + 1))))
        buffer = np.empty_like(chain)
        row["orthogonalization pass"] = best(
            lambda: remove_span(basis, chain, buffer)) / (_MAX_LAG + 1)
    row["floor"] = blocks * (row["block solve"] + row["orthogonalization pass"])
    return row


def measure(method, level, args):
    command = [sys.executable, __file__, "--child", method, str(level),
               "--n-components", str(args.n_components), "--n-samples", str(args.n_samples)]
    if args.warm:
        command.append("--warm")
    try:
        out = subprocess.run(command, capture_output=True, text=True, timeout=args.timeout,
                             check=True)
    except subprocess.TimeoutExpired:
        return None
    except subprocess.CalledProcessError as exc:
        print(exc.stderr, file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def fmt(x, spec=".2f"):
    return "-" if x is None else format(x, spec)


def print_stages(args):
    print(f"Where a first fit's time goes: RegularizedPCA(n_components={args.n_components}, "
          f"mu=1), {args.n_samples} samples, bumpy icospheres; seconds")
    header = ("       n | factorization | lambda_1 | eigen solve: operator | orthogonalization "
              "| Ritz checks | missed-pair check | rest | fit | vectors | floor | block solve "
              "| single solve")
    print(header)
    print("-" * len(header))
    for level in args.levels:
        r = measure("stages", level, args)
        if r is None:
            print(f"{10 * 4**level + 2:>8} | -")
            continue
        rest = r["fit"] - r["factorization"] - r["lambda_1"] - r["eigen solve"]
        eigen_other = (r["eigen solve"] - r["operator"] - r["orthogonalization"] - r["ritz"]
                       - r["check"])
        print(f"{r['n']:>8} | {r['factorization']:>13.2f} | {r['lambda_1']:>8.2f} | "
              f"{r['operator']:>21.2f} | {r['orthogonalization']:>17.2f} | {r['ritz']:>11.2f} | "
              f"{r['check']:>17.2f} | {rest + eigen_other:>4.2f} | {r['fit']:>5.2f} | {r['vectors']:>7} | "
              f"{r['floor']:>5.2f} | {1e3 * r['block solve']:>8.1f} ms | "
              f"{1e3 * r['single solve']:>9.1f} ms", flush=True)
    print("floor: the eigen solve's blocks times (one sparse solve of a block + a quarter "
          "of the pass of 4 blocks against half the final basis), each measured alone")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=int, nargs="+", default=[5, 6, 7, 8])
    parser.add_argument("--n-components", type=int, default=100)
    parser.add_argument("--n-samples", type=int, default=30)
    parser.add_argument("--timeout", type=float, default=600.0)
    parser.add_argument("--warm", action="store_true",
                        help="run each method once on a small mesh, in the same process, "
                             "before the measurement")
    parser.add_argument("--repeat", type=int, default=1,
                        help="run every measurement this many times, interleaved, and keep "
                             "the fastest of each (peak memory: the largest)")
    parser.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    parser.add_argument("--stages", action="store_true",
                        help="print where a first fit's time goes instead")
    parser.add_argument("--plot", help="save a log-log plot of time against n here")
    parser.add_argument("--child", nargs=2, metavar=("METHOD", "LEVEL"), help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.child:
        method, level = args.child[0], int(args.child[1])
        if method == "stages":
            result = run_stages(level, args.n_components, args.n_samples)
        else:
            if args.warm:  # the process's one-off costs, on a mesh of 2,562 vertices
                run_child(method, 4, args.n_components, args.n_samples)
            result = {"seconds": run_child(method, level, args.n_components, args.n_samples)}
        result["peak_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
        print(json.dumps(result))
        return
    if args.stages:
        print_stages(args)
        return

    rows = []
    lbo_methods = [m for m in ("lbo_chol", "lbo_chol1") if m in args.methods]
    header = (f"{'n':>8} | " + " | ".join(f"{m + ' s':>11}" for m in args.methods)
              + " | fit/lbo | refit/lbo | fit/best | refit/best | alg1/lbo"
              + " | peak GiB (fit, lbo, best)")
    print(f"RegularizedPCA(n_components={args.n_components}, mu=1), {args.n_samples} samples, "
          "bumpy icospheres; best = the faster CHOLMOD LBO basis"
          + (f"; fastest of {args.repeat} interleaved runs" if args.repeat > 1 else "")
          + ("; each after the same on a small mesh in its process" if args.warm else ""))
    print(header)
    print("-" * len(header))
    for level in args.levels:
        n = 10 * 4**level + 2
        runs = {m: [] for m in args.methods}
        for _ in range(args.repeat):  # interleaved, so that a slow spell hits every method
            for m in args.methods:
                runs[m].append(measure(m, level, args))
        results = {m: min((r for r in rs if r), key=lambda r: r["seconds"], default=None)
                   for m, rs in runs.items()}
        seconds = {m: (r["seconds"] if r else None) for m, r in results.items()}
        peaks = {m: (max(r["peak_gib"] for r in rs if r) if results[m] else None)
                 for m, rs in runs.items()}
        done = [m for m in lbo_methods if seconds[m] is not None]
        best = min(done, key=seconds.get) if done else None
        seconds["best"] = seconds[best] if best else None
        peaks["best"] = peaks[best] if best else None
        rows.append({"n": n, "seconds": seconds, "peak_gib": peaks})

        def ratio(m, baseline="lbo"):
            a, b = seconds.get(m), seconds.get(baseline)
            return None if a is None or b is None else a / b

        print(f"{n:>8} | " + " | ".join(f"{fmt(seconds[m]):>11}" for m in args.methods)
              + f" | {fmt(ratio('fit')):>7} | {fmt(ratio('refit')):>9} | "
              f"{fmt(ratio('fit', 'best')):>8} | {fmt(ratio('refit', 'best')):>10} | "
              f"{fmt(ratio('alg1')):>8} | "
              f"{fmt(peaks.get('fit'))}, {fmt(peaks.get('lbo'))}, {fmt(peaks.get('best'))}",
              flush=True)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.5))
        labels = {"fit": "RegularizedPCA fit", "refit": "refit, new mu",
                  "lbo": "LBO only: eigsh, sigma (SuperLU)",
                  "lbo_chol": "LBO only: eigsh, sigma, CHOLMOD OPinv",
                  "lbo_chol1": "the same, OpenMP at one thread",
                  "alg1": "Algorithm 1 (ARPACK + SuperLU)"}
        for m in args.methods:
            points = [(r["n"], r["seconds"][m]) for r in rows if r["seconds"][m] is not None]
            if points:
                ax.loglog(*zip(*points), "o-", label=labels[m])
        ax.set_xlabel("vertices")
        ax.set_ylabel("seconds")
        ax.set_title(f"{args.n_components} components, {args.n_samples} samples (2 cores)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"saved {args.plot}")


if __name__ == "__main__":
    main()
