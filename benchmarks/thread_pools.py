"""Fits and grids with skrpca's thread pools against the libraries' own, quiet and loaded.

The README's search on the TOSCA horse (19,248 vertices, 24 coordinate
functions, ``center=False``): ``RegularizedPCACV`` over ``n_components`` in
{20, 50, 100} and five ``mu``, ``GroupKFold(4)`` by pose, and a first
``RegularizedPCA(n_components=100)`` fit on a new Laplacian (with its
factorization and ``lambda_1``). Each is timed with
``skrpca.set_num_threads(1)`` (the default) and with
``set_num_threads(None)`` (the pools at the sizes numpy's and scipy's
OpenBLAS and OpenMP choose, one thread per processor), alone and beside
``--load`` CPU-bound processes (``while True: pass``). The settings
alternate within each repeat, so that other work on the machine falls on
both alike; the table gives each run and the ratio of each setting to the
default beside it.

Usage::

    python benchmarks/thread_pools.py
    python benchmarks/thread_pools.py --repeat 3 --load 2
"""

import argparse
import multiprocessing
import time

from sklearn.model_selection import GroupKFold

import skrpca
from skrpca import RegularizedPCA, RegularizedPCACV

from grid_search import tosca_problem  # this folder's

SETTINGS = {"default (1)": 1, "libraries' (None)": None}


def spin():
    while True:
        pass


def timed(function):
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--load", type=int, default=2,
                        help="CPU-bound processes beside the loaded runs")
    args = parser.parse_args()

    X, groups, fresh = tosca_problem()

    def first_fit():
        RegularizedPCA(100, laplacian=fresh(), center=False, random_state=0).fit(X)

    def grid():
        RegularizedPCACV((20, 50, 100), (1e-3, 1e-2, 1e-1, 1.0, 10.0), laplacian=fresh(),
                         center=False, cv=GroupKFold(4), random_state=0).fit(X, groups=groups)

    print(f"TOSCA horse, {X.shape[0]} rows x {X.shape[1]} vertices; "
          f"{multiprocessing.cpu_count()} processors")
    print(f"{'run':<10} | {'pools':<18} | {'first fit s':>11} | {'grid s':>7} | "
          f"{'fit / default':>13} | {'grid / default':>14}")
    print("-" * 88)
    for _ in range(args.repeat):
        for load in (0, args.load):
            spinners = [multiprocessing.Process(target=spin, daemon=True) for _ in range(load)]
            for process in spinners:
                process.start()
            try:
                times = {}
                for name, threads in SETTINGS.items():
                    previous = skrpca.set_num_threads(threads)
                    try:
                        times[name] = (timed(first_fit), timed(grid))
                    finally:
                        skrpca.set_num_threads(previous)
            finally:
                for process in spinners:
                    process.terminate()
                    process.join()
            base = times["default (1)"]
            label = "quiet" if load == 0 else f"{load} busy"
            for name, (fit, search) in times.items():
                print(f"{label:<10} | {name:<18} | {fit:11.2f} | {search:7.2f} | "
                      f"{fit / base[0]:13.2f} | {search / base[1]:14.2f}", flush=True)


if __name__ == "__main__":
    main()
