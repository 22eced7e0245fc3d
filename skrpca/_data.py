"""The data term of a fit when ``X`` is read by blocks of rows.

A fit needs the data only through ``G G^T = A^(1/2) C A^(1/2)`` (see
:mod:`skrpca._operators`). When ``X`` is a Dask array, a memory map, or an
array with more rows than a fit holds as they are, it is read by blocks of
rows and reduced to a factor ``G`` with few columns before any solver sees
it: the blockwise Gram ``sum_b Y_b^T Y_b`` (exact, one pass) where the
columns are few, else a randomized range finder over the rows (Halko,
Martinsson & Tropp, 2011) that keeps the leading ``rank`` directions of the
covariance and estimates the next eigenvalue, the part left out. Every pass
is a sum over blocks of rows, each block converted to float64 on its own, so
no more than one block of rows is ever in memory per worker and a float32
``X`` is never copied whole.
"""

import copy
import functools
import sys
from dataclasses import dataclass

import numpy as np

from ._operators import power_of_two
from ._solvers.krylov import KRYLOV_MAX_BYTES

__all__ = [
    "DataTerm",
    "RowBlocks",
    "by_row_blocks",
    "check_rows",
    "choose_reduction",
    "holds_rows",
    "is_out_of_core",
    "reduce_rows",
    "row_slices",
    "sketch_sizes",
]

# Rows of an in-memory array or a memory map read at a time: this many bytes in float64.
ROW_BLOCK_BYTES = 1 << 25

# Methods that go row by row read an in-memory array past this size by blocks of rows,
# as they read a memory map: a float32 array is then never copied to float64 whole.
IN_MEMORY_BLOCKS_BYTES = 4 * ROW_BLOCK_BYTES

# The Gram of the columns is formed only up to this many bytes.
GRAM_MAX_BYTES = KRYLOV_MAX_BYTES // 2

# Range finder: directions kept beyond twice the components, columns sketched beyond
# those kept (they converge the kept ones and estimate the first left out), passes.
EXTRA_RANK = 10
OVERSAMPLING = 10
RANGE_PASSES = 3

# Below this size against the largest entry of its column, an entry of centred rows is
# what the rounding of their mean can leave, whatever the rows.
ROUNDING = 64 * np.finfo(float).eps

# Products of entries stay inside the range of float64 numbers, with their precision, for
# entries up to 2**SAFE_EXPONENT in size and down to 2**-SAFE_EXPONENT.
SAFE_EXPONENT = 450


def row_exponents(rows):
    """:func:`power_of_two` of each row of the 2-D float ``rows`` (0 for a row of
    zeros or one holding ``inf``)."""
    largest = np.max(np.abs(rows), axis=1, initial=0.0)
    usable = np.isfinite(largest) & (largest > 0)
    return np.where(usable, -np.frexp(np.where(usable, largest, 1.0))[1], 0)


def weighted_norms(rows, mass):
    """``sqrt(sum_v mass_v rows[i, v]^2)`` of each row of the 2-D float ``rows``.

    Each row is scaled by a power of two that brings its largest entry into
    ``[0.5, 1)`` before it is squared, so that the squares neither overflow
    nor underflow where the norm itself is a float64 number (``inf`` where
    it is not, or where a row holds ``inf``).
    """
    k = row_exponents(rows)
    norms = np.sqrt((np.ldexp(rows, k[:, None]) ** 2) @ mass)
    with np.errstate(over="ignore"):
        return np.ldexp(norms, -k)


def is_rounding(sigma_1, column_largest, mass, n_samples, identical):
    """Whether ``sigma_1``, the largest variance of centred rows whose columns' largest
    entries are ``column_largest`` (in the same units), is only what the rounding of
    their mean leaves.

    An entry of column ``j`` is off by at most ``64 eps column_largest[j]``
    whatever the rows, so the rounding's variance is at most ``(64 eps)^2
    sum_j mass_j column_largest[j]^2 n / (n - 1)``; for rows that are all
    the same (``identical()`` says so; asked only then) ``64 + n`` for 64: a
    mean summed row by row is off by up to ``n`` roundings. Column by column,
    so that one column's large offset does not hide the variance of the others.
    """
    if sigma_1 <= 0:
        return False
    column_largest = np.asarray(column_largest, dtype=np.float64)
    # In units of the largest entry: the squares neither overflow nor underflow.
    largest = float(column_largest.max(initial=0.0))
    if not largest > 0:
        return False
    weighted = float((column_largest / largest) ** 2 @ mass)
    per_row = weighted * n_samples / max(n_samples - 1, 1)
    if sigma_1 / largest**2 <= ROUNDING**2 * per_row:
        return True
    summed = ((64 + n_samples) * np.finfo(float).eps) ** 2 * per_row
    return sigma_1 / largest**2 <= summed and bool(identical())


def check_variance_range(total_variance, k):
    """Raise if ``total_variance`` of ``X * 2**k`` is outside the range of float64
    numbers in the units of ``X``."""
    if total_variance > 0:
        with np.errstate(over="ignore", under="ignore"):
            total = float(np.ldexp(total_variance, -2 * k))
        if not np.isfinite(total) or total < np.finfo(float).tiny:
            raise ValueError(
                f"the variance of X ({total_variance:.3g} x 2**{-2 * k}) is outside the "
                "range of float64 numbers, so explained_variance_ and the model cannot "
                "hold it; multiply X by a constant (the basis does not depend on it)."
            )


def is_dask(X):
    """Whether ``X`` is a :class:`dask.array.Array` (without importing Dask)."""
    module = sys.modules.get("dask.array")
    return module is not None and isinstance(X, module.Array)


def is_out_of_core(X):
    """Whether ``X`` is read by blocks of rows whatever its size: a Dask array or a
    memory map."""
    return is_dask(X) or isinstance(X, np.memmap)


def holds_rows(n_samples, n_features):
    """Whether a fit keeps one column of ``G`` per row, as Krylov start vectors.

    It does while the start block and its image under ``L^+`` (two float64
    arrays of ``n_features x n_samples``) fit the memory of a Krylov basis,
    ``KRYLOV_MAX_BYTES``; past that the data term is reduced first.
    """
    return 2 * 8 * n_samples * n_features <= KRYLOV_MAX_BYTES


def sketch_sizes(n_samples, n_features, n_components):
    """``(rank, width)``: the directions the range finder keeps and the columns it
    sketches, at most the rank ``min(n_samples, n_features)`` of ``X``."""
    full = min(n_samples, n_features)
    rank = min(full, 2 * n_components + EXTRA_RANK)
    return rank, min(full, rank + OVERSAMPLING)


def choose_reduction(n_samples, n_features, width):
    """``"gram"`` or ``"range"``, by the cost of each in floating-point operations.

    The Gram pass costs ``n f^2`` and its eigendecomposition about ``4 f^3``;
    the range finder ``4 n f width`` per pass (``Y @ Q`` and ``Y^T`` times it)
    for ``RANGE_PASSES`` passes. The Gram is taken when it is no dearer and
    holds at most ``GRAM_MAX_BYTES``, and always when the sketch would be as
    wide as the columns are many.
    """
    if 8 * n_features**2 > GRAM_MAX_BYTES:
        return "range"
    if width >= n_features:
        return "gram"
    gram = n_samples * n_features**2 + 4 * n_features**3
    sketch = RANGE_PASSES * 4 * n_samples * n_features * width
    return "gram" if gram <= sketch else "range"


def check_rows(estimator, X):
    """Check a Dask array or memory map for a fit without reading it; set
    ``n_features_in_``. Finiteness is checked by the first pass."""
    shape = tuple(X.shape)
    if len(shape) != 2:
        raise ValueError(f"Expected a 2D array of shape (n_samples, n_features), got "
                         f"{len(shape)} dimensions.")
    if any(np.isnan(size) for size in shape):
        raise ValueError("X is a Dask array whose chunk sizes are unknown; call "
                         "X.compute_chunk_sizes() first.")
    if X.dtype.kind not in "fiub" or X.dtype.itemsize > 8:
        raise TypeError(f"X has dtype {X.dtype}; expected real numbers (float32 or "
                        "float64, or integers, converted block by block).")
    if shape[0] < 1 or shape[1] < 1:
        raise ValueError(f"Found array with shape {shape}; expected at least one sample "
                         "and one feature.")
    estimator.n_features_in_ = int(shape[1])
    estimator.__dict__.pop("feature_names_in_", None)
    return X


def row_slices(n_rows, n_columns):
    """Slices of rows of ``ROW_BLOCK_BYTES`` in float64 at ``n_columns`` columns a row."""
    step = max(1, ROW_BLOCK_BYTES // (8 * max(n_columns, 1)))
    for start in range(0, n_rows, step):
        yield slice(start, min(start + step, n_rows))


class RowBlocks:
    """``X`` read by blocks of rows: an ndarray (in memory or mapped) or a Dask array.

    Each :meth:`reduce` is one pass over ``X``: it applies a function to every
    block of rows and returns the sum of the results. A Dask array is reduced
    by Dask (the blocks summed in a tree, on whatever scheduler is active, a
    ``distributed.Client`` included); its chunks along the columns, if any,
    are merged first, so that each block holds whole rows.
    """

    def __init__(self, X):
        self.X = X
        if is_dask(X) and X.numblocks[1] > 1:
            self.X = X.rechunk({1: -1})
        self.shape = tuple(int(size) for size in X.shape)
        self.dtype = X.dtype
        self.passes = 0

    def _slices(self):
        return row_slices(*self.shape)

    def reduce(self, function, *arguments):
        """``sum_b function(X_b, *arguments)`` over the blocks ``X_b``, elementwise
        over the tuples ``function`` returns."""
        self.passes += 1
        if is_dask(self.X):
            import dask

            shared = [dask.delayed(argument) for argument in arguments]
            parts = [dask.delayed(function)(block, *shared)
                     for block in self.X.to_delayed().ravel()]
            while len(parts) > 1:  # a tree: no more than two partial sums a task
                parts = [dask.delayed(_add)(*parts[i:i + 2]) if i + 1 < len(parts)
                         else parts[i] for i in range(0, len(parts), 2)]
            (total,) = dask.compute(parts[0])
            return total
        total = None
        for rows in self._slices():
            part = function(self.X[rows], *arguments)
            total = part if total is None else _add(total, part)
        return total


def _add(first, second):
    return tuple(a + b for a, b in zip(first, second))


class _Extremes:
    """The least and largest entry of each column of the blocks seen: a part of a
    pass's result that ``+`` combines by minimum and maximum, where the rest is
    summed."""

    def __init__(self, low, high):
        self.low, self.high = low, high

    def __add__(self, other):
        return _Extremes(np.minimum(self.low, other.low), np.maximum(self.high, other.high))

    @property
    def largest(self):
        """``max |X|``; NaN or infinite where an entry is."""
        return float(np.max(np.abs([self.low.min(), self.high.max()])))

    def identical(self):
        """Whether every row is the same."""
        return bool(np.all(self.low == self.high))


def _extremes(block):
    # A block of no rows (a Dask array filtered by rows) gives the identities, which
    # integers do not hold.
    block = np.asarray(block)
    if block.dtype.kind not in "fc":
        block = block.astype(np.float64)
    return _Extremes(np.min(block, axis=0, initial=np.inf).astype(np.float64),
                     np.max(block, axis=0, initial=-np.inf).astype(np.float64))


def _centered(block, mean, weights, k):
    """``(block * 2**k - mean) * weights`` as a new float64 array (one block)."""
    Y = np.array(block, dtype=np.float64)
    if k:
        np.ldexp(Y, k, out=Y)
    Y -= mean
    Y *= weights
    return Y


def _block_sum(block, k):
    Y = np.ldexp(np.asarray(block, dtype=np.float64), k) if k else block
    return np.sum(Y, axis=0, dtype=np.float64), _extremes(block)


def _block_products(block, mean, weights, k, extremes, Q=None):
    """``Y^T Y`` (or ``Y^T Y Q``) and ``sum(Y**2)`` of one block, ``Y`` from
    :func:`_centered`; with ``extremes``, also 1 where the block's entries need
    other units (its products then zeros; 0 otherwise) and its extremes."""
    if extremes:
        found = _extremes(block)
        if not _in_range(found):  # the pass is made again, in other units
            shape = (block.shape[1],) * 2 if Q is None else Q.shape
            return np.zeros(shape), 0.0, 1, found
    Y = _centered(block, mean, weights, k)
    out = Y.T @ (Y if Q is None else Y @ Q), np.einsum("ij,ij->", Y, Y)
    return out + (0, found) if extremes else out


def _in_range(extremes):
    """Whether products of entries up to ``extremes.largest`` stay in float64's range."""
    largest = extremes.largest
    return bool(np.isfinite(largest)) and abs(power_of_two(largest)) <= SAFE_EXPONENT


@dataclass
class DataTerm:
    """A reduced data term: ``G G^T`` stands for ``A^(1/2) C A^(1/2)`` of
    ``X * 2**k``.

    Attributes
    ----------
    mean : ndarray of shape (n_features,)
        In the units of ``X``.
    G : ndarray of shape (n_features, rank)
        Orthogonal columns, of squared norms ``values``.
    values : ndarray of shape (rank,)
        The eigenvalues of ``G G^T``, descending.
    total_variance : float
        ``trace(A C)`` of the whole data, not only of the part kept.
    left_out : float
        An estimate of the largest eigenvalue of ``A^(1/2) C A^(1/2)`` left
        out of ``G G^T``; 0 when ``G G^T`` is exact.
    method : str
        ``"gram"`` or ``"range"``.
    passes : int
        Passes over ``X``, the mean's included.
    k : int
        The power of two of the units (0: those of ``X``).
    """

    mean: np.ndarray
    G: np.ndarray
    values: np.ndarray
    total_variance: float
    left_out: float
    method: str
    passes: int
    k: int = 0


def _check_finite(*arrays):
    if not all(np.all(np.isfinite(array)) for array in arrays):
        raise ValueError(NOT_FINITE)


def _check_entries(extremes):
    if not np.isfinite(extremes.largest):
        raise ValueError(NOT_FINITE)


NOT_FINITE = ("Input X contains NaN or infinity; expected finite values. For rows with "
              "missing entries (NaN where a vertex is not observed) use complete(X) on a "
              "fitted model.")


def _factor(values, vectors, n_rows, n_features):
    """``vectors * sqrt(values)`` of the numerically nonzero eigenvalues, descending."""
    order = np.argsort(values)[::-1]
    values, vectors = values[order], vectors[:, order]
    if values.size == 0 or values[0] <= 0:
        return np.zeros(0), vectors[:, :0]
    keep = values > values[0] * max(n_rows, n_features) * np.finfo(float).eps
    return values[keep], vectors[:, keep] * np.sqrt(values[keep])


def reduce_rows(rows, mass, center, n_components, random_state, method=None):
    """The data term of ``X`` (a :class:`RowBlocks`) for ``n_components`` components.

    Parameters
    ----------
    rows : RowBlocks
    mass : ndarray of shape (n_features,)
    center : bool
    n_components : int
        The components the fit asks for; the range finder keeps
        ``rank = 2 n_components + 10`` directions of the covariance (at most
        the rank of ``X``), and ``G G^T`` is exact when ``X - mean`` has at
        most that rank.
    random_state : RandomState
        Draws the range finder's start block.
    method : {"gram", "range"} or None
        ``None`` chooses by cost (:func:`choose_reduction`).

    Returns
    -------
    DataTerm
        In units of ``X * 2**k`` that keep the products of entries in range
        (``k = 0`` where they are in range as they are; with ``center=True`` a
        power of two that brings ``max |X|`` into ``[0.5, 1)``, found by the
        mean's pass). Rows that are all the same have no variance, as a single
        row. Raise if the variance is outside the range of float64 numbers.
    """
    n_samples, n_features = rows.shape
    weights = np.sqrt(mass) / np.sqrt(max(n_samples - 1, 1))
    k, extremes = 0, None
    if center:
        total, extremes = rows.reduce(_block_sum, 0)
        _check_entries(extremes)
        k = power_of_two(extremes.largest)
        if not _in_range(extremes) or not np.all(np.isfinite(total)):
            # The sum may have left the range of float64 numbers: again, in units of 2**k.
            total, _ = rows.reduce(_block_sum, k)
        else:
            total = np.ldexp(total, k)  # exact
        mean = total / n_samples
    else:
        mean = np.zeros(n_features)

    def first(function, *arguments):
        # The first pass of products, which finds the units where center=False: again in
        # units of 2**k if the entries are too large or too small for their products.
        nonlocal k
        if extremes is not None:
            return rows.reduce(function, mean, weights, k, False, *arguments)
        *out, skipped, found = rows.reduce(function, mean, weights, 0, True, *arguments)
        _check_entries(found)
        # Again where any block needed other units, even if all of them together do
        # not (blocks of entries on both sides of the bound).
        if skipped or not _in_range(found):
            k = power_of_two(found.largest)
            out = rows.reduce(function, mean, weights, k, False, *arguments)
        return tuple(out)

    rank, width = sketch_sizes(n_samples, n_features, n_components)
    if method is None:
        method = choose_reduction(n_samples, n_features, width)
    if method == "gram":
        gram, total_variance = first(_block_products)
        _check_finite(gram)
        values, G = _factor(*np.linalg.eigh(gram), n_samples, n_features)
        left_out = 0.0
    else:
        Q = np.linalg.qr(random_state.standard_normal((n_features, width)))[0]
        for step in range(RANGE_PASSES):
            # C Q, with C = Y^T Y summed over the blocks of
            # Y = (X 2**k - mean) A^(1/2) / sqrt(n - 1)
            if step == 0:
                CQ, total_variance = first(_block_products, Q)
                _check_finite(CQ)
            else:
                CQ, total_variance = rows.reduce(_block_products, mean, weights, k, False, Q)
            if step + 1 < RANGE_PASSES:
                Q = np.linalg.qr(CQ)[0]
        # Rayleigh-Ritz on span Q: the compressed covariance is Q Q^T C Q Q^T.
        ritz, rotation = np.linalg.eigh(Q.T @ CQ)
        ritz, rotation = ritz[::-1], rotation[:, ::-1]
        left_out = float(max(ritz[rank], 0.0)) if rank < width else 0.0
        values, G = _factor(ritz[:rank], Q @ rotation[:, :rank], n_samples, n_features)
        if rank == min(n_samples, n_features):
            left_out = 0.0  # the sketch spans the rows: nothing is left out
    if center and is_rounding(values[0] if values.size else 0.0,
                              np.ldexp(np.maximum(extremes.high, -extremes.low), k), mass,
                              n_samples, extremes.identical):
        values, G, total_variance, left_out = np.zeros(0), np.zeros((n_features, 0)), 0.0, 0.0
    check_variance_range(total_variance, k)
    return DataTerm(np.ldexp(mean, -k), np.asfortranarray(G), values, float(total_variance),
                    left_out, method, rows.passes, k)


# --- methods applied by blocks of rows ---------------------------------------------------

def _call(estimator, name, block, arguments, keywords):
    return getattr(estimator, name)(block, *arguments, **keywords)


def by_row_blocks(method=None, *, in_memory=True):
    """Apply an estimator's method ``method(self, X, ...)`` to ``X`` by blocks of rows
    when ``X`` is a Dask array or a memory map, or (with ``in_memory``) an
    in-memory array of more than ``IN_MEMORY_BLOCKS_BYTES``.

    A Dask array gives Dask arrays, lazy, one block per block of rows of
    ``X`` (chunks along the columns are merged first); a memory map or a
    large array gives ndarrays, computed one block of rows at a time. Anything
    else goes to ``method`` as it is. Used as ``@by_row_blocks`` or
    ``@by_row_blocks(in_memory=False)``.
    """
    if method is None:
        return functools.partial(by_row_blocks, in_memory=in_memory)
    name = method.__name__

    @functools.wraps(method)
    def wrapper(self, X, *arguments, **keywords):
        if is_dask(X) and X.ndim == 2:
            return _lazy_rows(self, name, X, arguments, keywords)
        if (isinstance(X, np.ndarray) and X.ndim == 2 and X.shape[0] > 0
                and (isinstance(X, np.memmap)
                     or (in_memory and X.nbytes > IN_MEMORY_BLOCKS_BYTES))):
            blocks = RowBlocks(X)
            parts = [method(self, np.asarray(X[rows]), *arguments, **keywords)
                     for rows in blocks._slices()]
            if isinstance(parts[0], tuple):
                return tuple(np.concatenate(group) for group in zip(*parts))
            return np.concatenate(parts)
        return method(self, X, *arguments, **keywords)

    return wrapper


def _lazy_rows(estimator, name, X, arguments, keywords):
    import dask
    import dask.array as da

    if X.numblocks[1] > 1:
        X = X.rechunk({1: -1})
    # The shapes and dtypes of the outputs, from one row of zeros (this also checks
    # that the model is fitted and that X has the columns it expects).
    probe = getattr(estimator, name)(np.zeros((1, X.shape[1]), dtype=X.dtype),
                                     *arguments, **keywords)
    several = isinstance(probe, tuple)
    probes = probe if several else (probe,)
    # A shallow copy: the outputs are those of the model as it is now, whatever a
    # later fit or set_params rebinds on the estimator before they are computed.
    shared = dask.delayed(copy.copy(estimator))
    parts = [dask.delayed(_call)(shared, name, block, arguments, keywords)
             for block in X.to_delayed().ravel()]
    outputs = []
    for k, out in enumerate(probes):
        out = np.asarray(out)
        pieces = [da.from_delayed(part[k] if several else part,
                                  shape=(n_rows, *out.shape[1:]), dtype=out.dtype)
                  for part, n_rows in zip(parts, X.chunks[0])]
        outputs.append(da.concatenate(pieces, axis=0))
    return tuple(outputs) if several else outputs[0]
