"""Eigen solvers for the regularized PCA problem.

Everything here works in the symmetric frame of :mod:`skrpca._operators`:
the leading eigenpairs of ``M = Pi (G G^T + t L^+) Pi``, where
``Pi = I - F F^T`` removes the span of an optional *forced* set of
orthonormal columns ``F`` (the constants, or the data span at ``mu = 0``),
restricted to ``range(Pi)``. The functions are pure: they read the
operator-only caches of the :class:`~skrpca.Laplacian` (its factorization
and null basis) and keep nothing.

- :mod:`.dense`: a dense symmetric eigendecomposition (small problems).
- :mod:`.arpack`: implicitly restarted Lanczos on the matrix-free operator.
- :mod:`.lanczos`: block Lanczos for the problem of one fit.
- :mod:`.krylov`: Rayleigh-Ritz in one block Krylov space
  ``span{S, L^+ S, (L^+)^2 S, ...}`` that serves every ``t`` and every data
  set ``G`` inside ``span S`` at once (the folds of a cross-validation and
  the refit), each answer checked by a bound on its true residual.
- :mod:`._blocks`: the block linear algebra the two Krylov solvers share.
- :mod:`.problem`: the whole problem of a fit (kept constants, the
  ``mu = 0`` limit) on top of any of them.
"""

from .._operators import ConvergenceError
from .arpack import solve_arpack
from .dense import solve_dense
from .krylov import (
    N_RANDOM,
    InBasis,
    KrylovBasis,
    RowSelection,
    krylov_capacity,
    krylov_fits,
    krylov_start,
    stack,
)
from .lanczos import solve_lanczos
from .problem import choose_solver, solve_problem

__all__ = [
    "N_RANDOM",
    "ConvergenceError",
    "InBasis",
    "KrylovBasis",
    "RowSelection",
    "choose_solver",
    "krylov_capacity",
    "krylov_fits",
    "krylov_start",
    "solve_arpack",
    "solve_dense",
    "solve_lanczos",
    "solve_problem",
    "stack",
]
