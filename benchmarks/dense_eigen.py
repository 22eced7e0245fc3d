"""The leading eigenpairs of a dense symmetric matrix, as the Krylov grid's
Rayleigh-Ritz step takes them, against scipy's subset driver.

For random symmetric matrices of ``m`` rows and ``k`` leading pairs, prints
the median time of ``scipy.linalg.eigh(H, subset_by_index=[m - k, m - 1],
driver="evr")`` (LAPACK's ``dsyevr``: bisection for the ``k`` values, inverse
iteration for their vectors) and of ``skrpca._solvers._blocks.leading_eigh``
(every value of the tridiagonal form by ``dsterf``, the same inverse
iteration), on one BLAS thread as the solvers run it, with their ratio.
``leading_eigh`` takes the bisection path itself where ``10 k < m``: the
``dsterf`` column shows the other path at every size, to place that rule.
The grid of the TOSCA horse solves 24 problems of up to 588 rows for 100
pairs. ``--steps`` prints instead the time of each LAPACK step at the first
size and the last number of pairs: the reduction to tridiagonal form
(``dsytrd``), the values by bisection (``dstebz``), by root-free QR
(``dsterf``) and by MRRR with their vectors (``dstemr``), the vectors by
inverse iteration (``dstein``) and their way back (``dormqr``).

Usage::

    python benchmarks/dense_eigen.py
    python benchmarks/dense_eigen.py --sizes 588 --pairs 100 --repeat 15
    python benchmarks/dense_eigen.py --sizes 588 --pairs 100 --steps
"""

import argparse
import time

import numpy as np
import scipy.linalg
from scipy.linalg import lapack
from threadpoolctl import threadpool_limits

from skrpca._solvers import _blocks


def median_ms(function, H, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        function(H)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def steps(m, k, repeat):
    """The time of each LAPACK step for the leading ``k`` pairs of one ``m x m`` matrix."""
    A = np.random.default_rng(0).standard_normal((m, m))
    H = A + A.T
    work = int(lapack.dsytrd_lwork(m, lower=1)[0])
    reduced, d, e, tau, _ = lapack.dsytrd(H, lower=1, lwork=work)
    values = np.sort(lapack.dsterf(d, e)[0])[m - k:]
    one = np.ones(m, dtype=np.int32)
    ends = np.zeros(m, dtype=np.int32)
    ends[0] = m
    vectors = lapack.dstein(d, e, values, one, ends)[0]
    below = np.asfortranarray(reduced[1:, :-1])
    rows = [
        ("dsytrd, the tridiagonal form", lambda _: lapack.dsytrd(H, lower=1, lwork=work)),
        (f"dstebz, bisection for {k} values",
         lambda _: lapack.dstebz(d, e, 3, 0.0, 0.0, m - k + 1, m, 0.0, "E")),
        (f"dsterf, all {m} values", lambda _: lapack.dsterf(d, e)),
        (f"dstemr, {k} values and vectors (MRRR)",
         lambda _: lapack.dstemr(d.copy(), np.append(e, 0.0), 3, 0.0, 0.0, m - k + 1, m)),
        (f"dstein, {k} vectors", lambda _: lapack.dstein(d, e, values, one, ends)),
        (f"dormqr, {k} vectors back", lambda _: lapack.dormqr(
            "L", "N", below, tau, vectors[1:, :k], lwork=64 * k)),
    ]
    print(f"m = {m}, k = {k}, one thread")
    with threadpool_limits(1):
        for name, function in rows:
            print(f"{name:<40} | {median_ms(function, None, repeat):6.1f} ms", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[200, 400, 588, 800])
    parser.add_argument("--pairs", type=int, nargs="+", default=[10, 20, 40, 60, 100])
    parser.add_argument("--repeat", type=int, default=9)
    parser.add_argument("--steps", action="store_true")
    args = parser.parse_args()
    if args.steps:
        steps(args.sizes[0], args.pairs[-1], args.repeat)
        return
    rng = np.random.default_rng(0)
    print(f"{'m':>5} {'k':>5} | {'dsyevr ms':>9} | {'dsterf ms':>9} | {'ratio':>5} | path taken")
    with threadpool_limits(1):
        for m in args.sizes:
            A = rng.standard_normal((m, m))
            H = A + A.T
            for k in args.pairs:
                if k > m:
                    continue
                subset = median_ms(lambda H: scipy.linalg.eigh(
                    H, subset_by_index=[m - k, m - 1], driver="evr", check_finite=False),
                    H, args.repeat)
                whole = median_ms(lambda H: _blocks._tridiagonal_eigh(H, k), H, args.repeat)
                path = "dsyevr" if 10 * k < m else "dsterf"
                print(f"{m:5d} {k:5d} | {subset:9.1f} | {whole:9.1f} | {whole / subset:5.2f} | "
                      f"{path}", flush=True)


if __name__ == "__main__":
    main()
