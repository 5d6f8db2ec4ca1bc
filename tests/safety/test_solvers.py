"""The projections of cortege.safety.solvers and the centralised working set against DAQP."""

import numpy as np
import pytest
from qpsolvers import solve_qp

from cortege.model import state_from_planar
from cortege.safety import Circle, SafetyFilter, Wall
from cortege.safety.barriers import circle_barrier, pair_barrier, wall_barrier
from cortege.safety.solvers import project_halfspace, project_pair, solve_2d, solve_dense_qp


def _daqp(x_hat, A, b):
    """min ½‖x − x̂‖² s.t. A x ≥ b, straight through qpsolvers/DAQP (None: infeasible)."""
    return solve_qp(np.eye(len(x_hat)), -x_hat, -A, -b, solver="daqp", primal_tol=1e-12)


def test_closed_forms_equal_daqp_with_one_active_constraint():
    rng = np.random.default_rng(10)
    for _ in range(100):
        u_hat = rng.normal(0, 2, 2)
        a = rng.normal(0, 1, 2) * rng.uniform(0.1, 10)
        b = a @ u_hat + rng.uniform(0.01, 3)  # violated at û: the constraint is active
        np.testing.assert_allclose(project_halfspace(u_hat, a, b), _daqp(u_hat, a[None], np.array([b])), atol=1e-9)
        ui, uj = rng.normal(0, 2, 2), rng.normal(0, 2, 2)
        b2 = a @ (ui - uj) + rng.uniform(0.01, 3)
        G = np.concatenate((a, -a))[None]
        ref = _daqp(np.concatenate((ui, uj)), G, np.array([b2]))
        got = np.concatenate(project_pair(ui, uj, a, b2))
        np.testing.assert_allclose(got, ref, atol=1e-9)
    # satisfied constraints leave û alone; vectorised over leading axes
    u_hat = rng.normal(0, 1, (5, 3, 2))
    a = rng.normal(0, 1, (5, 3, 2))
    b = np.sum(a * u_hat, axis=-1) - 1.0
    np.testing.assert_array_equal(project_halfspace(u_hat, a, b), u_hat)


def _random_problems(rng, m, K, feasible=True):
    A = rng.normal(0, 1, (m, K, 2)) * rng.uniform(0.2, 5, (m, K, 1))
    if feasible:
        u0 = rng.normal(0, 2, (m, 2))
        slack = rng.exponential(0.5, (m, K)) * (rng.uniform(size=(m, K)) < 0.7)
        b = np.einsum("mki,mi->mk", A, u0) - slack
    else:
        b = rng.normal(1.0, 2.0, (m, K))
    counts = rng.integers(1, K + 1, m)
    mask = np.arange(K)[None, :] < counts[:, None]
    u_hat = rng.normal(0, 3, (m, 2))
    return u_hat, A, b, mask


def test_solve_2d_equals_daqp_on_random_feasible_problems():
    rng = np.random.default_rng(11)
    u_hat, A, b, mask = _random_problems(rng, 200, 8)
    u, feasible = solve_2d(u_hat, A, b, mask)
    assert feasible.all()
    moved = 0
    for k in range(200):
        ref = _daqp(u_hat[k], A[k][mask[k]], b[k][mask[k]])
        np.testing.assert_allclose(u[k], ref, atol=1e-7, err_msg=f"problem {k}")
        moved += not np.allclose(ref, u_hat[k])
    assert moved > 150  # most problems have an active constraint


def test_solve_2d_flags_infeasible_problems():
    # u_x ≥ 1 and −u_x ≥ 1 cannot both hold; the second problem is fine
    A = np.array([[[1.0, 0.0], [-1.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]]])
    b = np.array([[1.0, 1.0], [1.0, 1.0]])
    u, feasible = solve_2d(np.zeros((2, 2)), A, b, np.ones((2, 2), dtype=bool))
    assert feasible.tolist() == [False, True]
    np.testing.assert_allclose(u, [[0.0, 0.0], [1.0, 1.0]])
    # random problems: the same verdict as DAQP, and the optimum where feasible
    rng = np.random.default_rng(12)
    u_hat, A, b, mask = _random_problems(rng, 300, 6, feasible=False)
    u, feasible = solve_2d(u_hat, A, b, mask)
    verdicts = []
    for k in range(300):
        ref = _daqp(u_hat[k], A[k][mask[k]], b[k][mask[k]])
        verdicts.append(ref is not None)
        if ref is not None:
            np.testing.assert_allclose(u[k], ref, atol=1e-7)
    assert feasible.tolist() == verdicts
    assert 30 < np.sum(~feasible) < 270  # both kinds occur


def test_dense_qp_solves_and_measures_infeasibility():
    rng = np.random.default_rng(13)
    x_hat = rng.normal(0, 1, 6)
    G = rng.normal(0, 1, (5, 6))
    h = G @ rng.normal(0, 1, 6) + 0.1
    sol = solve_dense_qp(x_hat, G, h)
    assert sol.ok and sol.slack == 0.0
    np.testing.assert_allclose(sol.x, solve_qp(np.eye(6), -x_hat, G, h, solver="daqp"), atol=1e-9)
    # x ≤ −1 and x ≥ 1: the slack problem splits the violation of 2, slack 1 each
    bad = solve_dense_qp(np.zeros(1), np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]))
    assert not bad.ok
    assert bad.slack == pytest.approx(1.0, rel=1e-5)


def _full_qp(p, v, a, u_hat, Ds, gamma, obstacles):
    """All pair and obstacle constraints of one instance as one DAQP QP (no working set)."""
    n = len(p)
    rows, rhs = [], []
    for i in range(n):
        for j in range(i + 1, n):
            _, nv, b = pair_barrier(p[i] - p[j], v[i] - v[j], a[i] + a[j], Ds, gamma)
            row = np.zeros(2 * n)
            row[2 * i:2 * i + 2], row[2 * j:2 * j + 2] = nv, -nv
            rows.append(row)
            rhs.append(b)
        for o in obstacles:
            if isinstance(o, Circle):
                _, nv, b = circle_barrier(p[i], v[i], a[i], o.center, o.radius, gamma, Ds / 2)
            else:
                _, nv, b = wall_barrier(p[i], v[i], a[i], o.point, o.normal, Ds / 2, gamma)
            row = np.zeros(2 * n)
            row[2 * i:2 * i + 2] = nv
            rows.append(row)
            rhs.append(b)
    return _daqp(u_hat.ravel(), np.array(rows), np.array(rhs))


def test_the_centralised_working_set_is_the_full_qp():
    rng = np.random.default_rng(14)
    Ds, gamma = 0.4, 1.5
    obstacles = (Circle((0.0, 0.0), 0.3), Wall((0.0, -2.5), (0.0, 1.0)))
    compared = 0
    qp_solves = 0
    for trial in range(80):
        n = int(rng.integers(3, 10))
        a = rng.uniform(0.5, 2.0, n)
        p = rng.uniform(-2, 2, (n, 2))
        if min(np.min(np.linalg.norm(p[:, None] - p[None], axis=-1) + 9 * np.eye(n)), 9) < 1.2 * Ds:
            continue
        v = rng.normal(0, 0.8, (n, 2))
        u_hat = -1.5 * p + rng.normal(0, 1, (n, 2))  # everyone heads for the middle
        f = SafetyFilter(radius=Ds, acceleration=tuple(a), gain=gamma, cutoff=100.0, bias=0.0, obstacles=obstacles)
        ref = _full_qp(p, v, a, u_hat, Ds, gamma, obstacles)
        u, step = f.apply(state_from_planar(p, v)[None], u_hat[None])
        if ref is None:
            assert step.infeasible.any()
            continue
        assert not step.infeasible.any()
        np.testing.assert_allclose(u[0], ref.reshape(n, 2), atol=1e-6, err_msg=f"trial {trial}")
        compared += 1
        qp_solves += f.stats.qp_solves
    assert compared >= 40
    assert qp_solves > 5  # components with several constraints were solved by the dense QP


def test_batch_members_are_independent_problems():
    rng = np.random.default_rng(15)
    n, B = 6, 3
    p = rng.uniform(-1.5, 1.5, (B, n, 2))
    p[..., 0] += 0.8 * np.arange(n)  # spread along x, neighbours within the cutoff
    v = rng.normal(0, 1, (B, n, 2))
    u_hat = rng.normal(0, 2, (B, n, 2))
    for mode in ("centralised", "decentralised"):
        f = SafetyFilter(radius=0.4, acceleration=1.0, mode=mode, bias=0.02)
        together, _ = f.apply(state_from_planar(p, v), u_hat)
        for k in range(B):
            alone, _ = SafetyFilter(radius=0.4, acceleration=1.0, mode=mode, bias=0.02).apply(
                state_from_planar(p[k:k + 1], v[k:k + 1]), u_hat[k:k + 1])
            np.testing.assert_allclose(together[k], alone[0], atol=1e-9)
        assert f.stats.constraints > 0


def test_the_sparse_qp_equals_the_dense_one_and_measures_infeasibility():
    import scipy.sparse as sp

    from cortege.safety.solvers import solve_sparse_qp

    rng = np.random.default_rng(16)
    x_hat = rng.normal(0, 1, 40)
    G = sp.random(60, 40, density=0.1, random_state=3, format="csc")
    h = G @ rng.normal(0, 1, 40) + 0.05
    dense, sparse = solve_dense_qp(x_hat, G.toarray(), h), solve_sparse_qp(x_hat, G, h)
    assert dense.ok and sparse.ok
    np.testing.assert_allclose(sparse.x, dense.x, atol=1e-6)
    bad = solve_sparse_qp(np.zeros(1), sp.csc_matrix([[1.0], [-1.0]]), np.array([-1.0, -1.0]))
    assert not bad.ok and bad.slack == pytest.approx(1.0, rel=1e-4)


def test_a_jam_goes_to_the_sparse_qp_and_is_still_the_full_optimum():
    """121 robots on a tight grid all converging: one component larger than DENSE_MAX_ROBOTS,
    solved by Clarabel; the answer is one DAQP QP over every pair within the cutoff."""
    from cortege.safety.filter import DENSE_MAX_ROBOTS
    from cortege.safety.neighbours import pairs_brute

    Ds, n = 0.5, 121
    grid = np.stack(np.meshgrid(np.arange(11), np.arange(11)), -1).reshape(-1, 2) * 1.1 * Ds
    p = grid - grid.mean(axis=0)
    v = -0.5 * p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-9)
    u_hat = -1.0 * p
    f = SafetyFilter(radius=Ds, acceleration=1.0, bias=0.0)
    u, step = f.apply(state_from_planar(p, v)[None], u_hat[None])
    assert f.stats.sparse_solves >= 1 and n > DENSE_MAX_ROBOTS and not step.infeasible.any()
    i, j = pairs_brute(p, f.effective_cutoff)
    _, nv, b = pair_barrier(p[i] - p[j], v[i] - v[j], 2.0, Ds, 1.0)
    A = np.zeros((len(i), 2 * n))
    rows = np.arange(len(i))
    A[rows, 2 * i], A[rows, 2 * i + 1], A[rows, 2 * j], A[rows, 2 * j + 1] = nv[:, 0], nv[:, 1], -nv[:, 0], -nv[:, 1]
    ref = _daqp(u_hat.ravel(), A, b).reshape(n, 2)
    np.testing.assert_allclose(u[0], ref, atol=1e-6)
    assert np.max(np.abs(ref - u_hat)) > 0.5  # the jam really is filtered
