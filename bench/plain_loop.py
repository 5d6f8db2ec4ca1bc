"""The floor cortege's kernel is measured against (issue 14): a plain fused numba RK4 loop over the
same platoon step — one thread, no robust term, no recording, no noise, no delay, no counts.

The closed loop is bench_simulation.platoon(n) with ρ = 0 for every robot: robot 0 tracks the
straight line p_r(t) = p0 + v_r t (``Ramp((0.4, 0.0))``: a_r = 0) with u = K e,
e = (x − x_r, y − y_r, v cos θ − v_rx, v sin θ − v_ry); follower i with u = K e,
e = (p_i − p_{i−1} − d_i, v_i(cos θ_i, sin θ_i) − v_{i−1}(cos θ_{i−1}, sin θ_{i−1})); then
a = cos θ u0 + sin θ u1, ω = (cos θ u1 − sin θ u0)/v_eff with v_eff = min(v, −v_min) for v < 0,
max(v, v_min) otherwise (cortege.model.effective_speed; no saturation), and ẋ = (v cos θ,
v sin θ, ω, a).  Classical RK4, every stage's law evaluated with the predecessor's stage state.

How it is written: one pass over the chain per RK4 stage, scalar code, the stage state updated in
place (the predecessor's stage position and planar velocity carried in four scalars, since its row
is overwritten before the follower reads it), nothing allocated in the step loop.  A wavefront
variant — all four stages of robot i in one visit, its 16 stage values kept for robot i + 1 — ran
at the same speed (36–45 ns per robot-step on this machine, both), so the plainer one stays.

    .venv/bin/python bench/plain_loop.py     # the agreement check against cortege's numpy engine
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).parent))
from bench_simulation import DT, platoon  # noqa: E402

from cortege.simulator import simulate  # noqa: E402
from cortege.simulator.fpenv import flush_subnormals, restore  # noqa: E402


@njit(cache=True, error_model="numpy")
def run(X, steps, dt, K, d, ref_p0, ref_v, t0=0.0, v_min=1e-3, BtP=None, rho=0.0, layer=1.0):
    """Advance ``X`` (n, 4) = (x, y, θ, v) in place by ``steps`` RK4 steps of ``dt`` from time t0.

    K (2, 4) shared gain; d (n − 1, 2) the followers' offsets to their predecessors; the leader's
    reference p_r(t) = ref_p0 + ref_v t.  With ``BtP`` (2, 4) the followers' law has the robust
    term of (3.8) with a boundary layer, shared by every follower: u = K e − ρ w / max(‖w‖, layer),
    w = BᵀP e (the leader's ρ is 0) — not the floor of target (a), the same law as the kernel's for
    an information row; without it (the default) that code is not compiled.  Subnormals are flushed to
    zero during the call, as in the kernel (cortege.simulator.fpenv): with the robust term the
    column's lateral errors reach the subnormal range at 10³ robots (98 against 50 ns per robot-step
    unflushed).  Returns X."""
    fp = flush_subnormals()
    n = X.shape[0]
    S = X.copy()  # the stage state
    A = np.empty_like(X)  # k1 + 2 k2 + 2 k3 + k4
    k00, k01, k02, k03 = K[0, 0], K[0, 1], K[0, 2], K[0, 3]
    k10, k11, k12, k13 = K[1, 0], K[1, 1], K[1, 2], K[1, 3]
    rpx, rpy, rvx, rvy = ref_p0[0], ref_p0[1], ref_v[0], ref_v[1]
    h = 0.5 * dt
    w6 = dt / 6.0
    for k in range(steps):
        t = t0 + k * dt
        for s in range(4):
            ts = t if s == 0 else (t + h if s < 3 else t + dt)
            f = h if s < 2 else dt  # the next stage's step (s < 3)
            wgt = 1.0 if (s == 0 or s == 3) else 2.0
            px = py = pvx = pvy = 0.0  # the predecessor's stage position and planar velocity
            for i in range(n):
                x, y, th, v = S[i, 0], S[i, 1], S[i, 2], S[i, 3]
                c = math.cos(th)
                sn = math.sin(th)
                vx = v * c
                vy = v * sn
                if i == 0:
                    e0 = x - (rpx + rvx * ts)
                    e1 = y - (rpy + rvy * ts)
                    e2 = vx - rvx
                    e3 = vy - rvy
                else:
                    e0 = x - px - d[i - 1, 0]
                    e1 = y - py - d[i - 1, 1]
                    e2 = vx - pvx
                    e3 = vy - pvy
                px, py, pvx, pvy = x, y, vx, vy  # S[i] is overwritten below: keep what robot i + 1 needs
                u0 = k00 * e0 + k01 * e1 + k02 * e2 + k03 * e3
                u1 = k10 * e0 + k11 * e1 + k12 * e2 + k13 * e3
                if BtP is not None and i > 0:
                    w0 = BtP[0, 0] * e0 + BtP[0, 1] * e1 + BtP[0, 2] * e2 + BtP[0, 3] * e3
                    w1 = BtP[1, 0] * e0 + BtP[1, 1] * e1 + BtP[1, 2] * e2 + BtP[1, 3] * e3
                    coef = -(rho / max(math.sqrt(w0 * w0 + w1 * w1), layer))
                    u0 = u0 + coef * w0
                    u1 = u1 + coef * w1
                a = c * u0 + sn * u1
                veff = min(v, -v_min) if v < 0.0 else max(v, v_min)
                om = (c * u1 - sn * u0) / veff
                if s == 0:
                    A[i, 0] = vx
                    A[i, 1] = vy
                    A[i, 2] = om
                    A[i, 3] = a
                else:
                    A[i, 0] += wgt * vx
                    A[i, 1] += wgt * vy
                    A[i, 2] += wgt * om
                    A[i, 3] += wgt * a
                if s < 3:
                    S[i, 0] = X[i, 0] + f * vx
                    S[i, 1] = X[i, 1] + f * vy
                    S[i, 2] = X[i, 2] + f * om
                    S[i, 3] = X[i, 3] + f * a
                else:
                    for j in range(4):
                        X[i, j] += w6 * A[i, j]
                        S[i, j] = X[i, j]
    restore(fp)
    return X


def args_for(loop, x0: np.ndarray):
    """``run``'s arguments for bench_simulation.platoon's loop and start (one batch member)."""
    ref = loop.reference
    X = np.ascontiguousarray(x0[0, :, :4], dtype=float).copy()
    return X, np.ascontiguousarray(loop.K[0]), np.ascontiguousarray(loop.offsets.offsets, dtype=float), \
        np.asarray(ref.start, dtype=float), np.asarray(ref.velocity, dtype=float)


def robust_args(loop) -> tuple:
    """``run``'s trailing arguments (t0, v_min, BtP, ρ, layer) for the robust term of bench_simulation.platoon's
    followers (robot 1's: every follower has the same)."""
    return 0.0, float(loop.v_min), np.ascontiguousarray(loop.BtP[1]), float(loop.rho[1]), float(loop.layer[1])


def check(n: int = 5, steps: int = 200, rtol: float = 1e-9, seed: int = 0, robust: bool = False) -> float:
    """Run ``run`` and cortege's numpy engine (the platoon with ρ = 0 for every robot, or with ``robust``
    the benchmark's ρ and the robust term) from the same start — the benchmark column perturbed (seeded)
    so that every term of the law is exercised — for ``steps`` steps; assert the final states agree
    to ``rtol`` relative; return the largest relative difference."""
    loop, x0 = platoon(n)
    if not robust:
        loop = dataclasses.replace(loop, rho=np.zeros(n))
    rng = np.random.default_rng(seed)
    x0 = x0 + rng.normal(0.0, [0.05, 0.05, 0.2, 0.05], x0.shape)
    X, K, d, p0, v = args_for(loop, x0)
    mine = run(X, steps, DT, K, d, p0, v, *(robust_args(loop) if robust else ()))
    ref = simulate(loop, x0, dt=DT, t_final=steps * DT, record_interval=steps * DT, engine="numpy").state[-1, 0]
    err = float(np.max(np.abs(mine - ref)) / np.max(np.abs(ref)))
    assert err <= rtol, f"plain loop and numpy engine differ: {err:.3g} relative > {rtol:g}"
    return err


if __name__ == "__main__":
    for n in (2, 5, 50):
        print(f"N = {n}: plain loop vs numpy engine, 200 steps: max relative difference {check(n):.2e}; "
              f"with the robust term {check(n, robust=True):.2e}")
