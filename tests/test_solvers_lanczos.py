"""Block Lanczos for one fit, against dense linear algebra."""

import re

import numpy as np
import pytest
import scipy.linalg
from conftest import assert_eigenpairs, dense_operator, icosphere, leading, symmetric_problem

from skrpca._solvers import lanczos


@pytest.mark.parametrize("use_forced", [True, False])
@pytest.mark.parametrize("t", [0.0, 1e-3, 1.0])
def test_lanczos_matches_numpy(sphere_problem, use_forced, t):
    laplacian, G = sphere_problem
    forced = laplacian._null_basis() if use_forced else None
    n = 30 if t else 2
    M = dense_operator(laplacian, G, t, forced)
    values, vectors = lanczos.solve_lanczos(laplacian, G, t, n, forced,
                                             random_state=np.random.RandomState(0))
    assert_eigenpairs(M, values, vectors, leading(M, n, forced))
    if forced is not None:
        assert np.abs(forced.T @ vectors).max() < 1e-10


def test_lanczos_removes_a_forced_data_span(sphere_problem):
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    U, singular, _ = np.linalg.svd(G, full_matrices=False)
    U = U[:, singular > 1e-10 * singular[0]]
    forced = np.hstack([U, np.linalg.qr(null - U @ (U.T @ null))[0]])
    values, vectors = lanczos.solve_lanczos(laplacian, None, 1.0, 10, forced,
                                             random_state=np.random.RandomState(1))
    M = dense_operator(laplacian, None, 1.0, forced)
    assert_eigenpairs(M, values, vectors, leading(M, 10, forced))
    assert np.abs(forced.T @ vectors).max() < 1e-10


@pytest.mark.parametrize("n_pairs, capacities", [(15, range(24, 200, 8)),
                                                  (40, range(60, 260, 16))])
def test_accepted_lanczos_pairs_meet_the_tolerance_on_their_true_residual(
        sphere_problem, n_pairs, capacities):
    # 15 pairs: one vector at a time; 40 pairs: 4-column blocks in rounds of chains.
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 0.5, null)
    outcomes = []
    for capacity in capacities:
        result = lanczos.solve_lanczos(laplacian, G, 0.5, n_pairs, null, tol=1e-9,
                                        random_state=np.random.RandomState(2),
                                        capacity=capacity)
        outcomes.append(result is not None)
        if result is not None:
            values, vectors = result
            residual = np.linalg.norm(M @ vectors - vectors * values, axis=0)
            assert np.all(residual <= 1e-9 * values + 1e-13 * values[0])
    # Rejected while the basis was small, accepted once it holds the pairs.
    assert not outcomes[0] and outcomes[-1]


def lanczos_rounds(capsys):
    """The rounds of blocks the last verbose solve reported, as {chain length: count}."""
    line = [row for row in capsys.readouterr().out.splitlines() if "rounds of blocks" in row][-1]
    chains = re.search(r"rounds of blocks: ([^)]*)\)", line).group(1)
    return {int(b): int(a) for a, b in re.findall(r"(\d+) of (\d+)", chains)}


@pytest.mark.parametrize("t", [1e-3, 1e-2, 1.0])
def test_rounds_of_chained_blocks_match_numpy(sphere_problem, t, capsys):
    # 40 pairs: 4-column blocks in rounds of up to 4. At t = 1e-3 the data's pairs stand
    # far above the rest, the chains lose orthogonality fastest and the rounds shorten.
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, t, null)
    values, vectors = lanczos.solve_lanczos(laplacian, G, t, 40, null,
                                             random_state=np.random.RandomState(4), verbose=2)
    assert_eigenpairs(M, values, vectors, leading(M, 40, null), rtol=1e-10)
    assert max(lanczos_rounds(capsys)) > 1


def test_discarded_rounds_leave_the_blocks_to_single_steps(sphere_problem, monkeypatch, capsys):
    # A chain that lost more than _LAG_DISCARD is thrown away; here every chain is.
    monkeypatch.setattr(lanczos, "_LAG_DISCARD", 0.0)
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 1.0, null)
    values, vectors = lanczos.solve_lanczos(laplacian, G, 1.0, 30, null,
                                             random_state=np.random.RandomState(6), verbose=2)
    assert_eigenpairs(M, values, vectors, leading(M, 30, null), rtol=1e-10)
    assert set(lanczos_rounds(capsys)) == {1}


def test_a_round_that_exhausts_the_space_hands_over_to_single_steps(sphere_problem, capsys):
    # Without the prior the operator has the data's rank, 3: the chain's QR fails, and the
    # block-by-block steps fill the basis with random columns.
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 0.0, null)
    values, vectors = lanczos.solve_lanczos(laplacian, G, 0.0, 2, null, block=4,
                                             random_state=np.random.RandomState(7), verbose=2)
    assert_eigenpairs(M, values, vectors, leading(M, 2, null))
    assert set(lanczos_rounds(capsys)) == {1}


def test_lanczos_reaches_the_modes_symmetric_data_miss():
    laplacian, G = symmetric_problem()
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 50.0, null)
    values, vectors = lanczos.solve_lanczos(laplacian, G, 50.0, 8, null,
                                             random_state=np.random.RandomState(3))
    assert_eigenpairs(M, values, vectors, leading(M, 8, null))


@pytest.mark.parametrize("t", [1e-3, 1.0])
def test_lanczos_finds_every_copy_of_a_repeated_eigenvalue(round_sphere, t):
    # One vector at a time (the block width for 10 pairs) spans one direction of each
    # eigenspace the data leave repeated; the check for missed pairs brings in the others.
    V, _ = icosphere(3)
    X = np.vstack([V.T * (1 + 0.1 * i) for i in range(3)])
    G = (X * np.sqrt(round_sphere.mass)).T / np.sqrt(len(X) - 1)
    null = round_sphere._null_basis()
    M = dense_operator(round_sphere, G, t, null)
    reference = leading(M, 10, null)
    assert np.sum(np.isclose(reference, reference[3], rtol=1e-9)) == 5
    values, vectors = lanczos.solve_lanczos(round_sphere, G, t, 10, null,
                                             random_state=np.random.RandomState(0))
    assert_eigenpairs(M, values, vectors, reference)


def test_missed_pair_check_finds_a_left_out_copy(round_sphere):
    null = round_sphere._null_basis()
    M = dense_operator(round_sphere, None, 1.0, null)
    basis = scipy.linalg.qr(null, mode="full")[0][:, null.shape[1]:]
    values, vectors = np.linalg.eigh(basis.T @ M @ basis)
    values, vectors = values[::-1][:9], (basis @ vectors)[:, ::-1][:, :9]
    rng = np.random.RandomState(1)
    # The leading 8 pairs (the first 3 and 5 copies) and one of the 7 copies that follow.
    assert not lanczos._missed_pair(round_sphere, None, 1.0, null, values, vectors, 1, rng, 0)
    # Without the second of the leading 3 copies, the 8 others are not the leading 8.
    kept = np.delete(np.arange(9), 1)
    assert lanczos._missed_pair(round_sphere, None, 1.0, null, values[kept],
                                 vectors[:, kept], 1, rng, 0)
