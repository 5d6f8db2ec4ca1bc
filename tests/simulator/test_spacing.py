"""Spacing policies in the simulator (issue 12): headway, CACC (filter state, link delay),
leader-predecessor (the chain recurrence) and feed-forward (body-frame) offsets, in the numpy
reference and the compiled kernel."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cortege.control import Saturation, gain_matrix, leader_predecessor_gains
from cortege.model import planar_velocity
from cortege.signals.delay import SinusoidalDelay
from cortege.signals.formation import ConstantOffsets, column, predecessor_offsets
from cortege.signals.noise import NoiseStream, UniformNoise
from cortege.signals.references import Harmonic, Ramp, Sum, circle
from cortege.simulator import PlatoonLoop, kernel, simulate
from cortege.spacing import SpacingPolicy

from ._platoons import near_column

needs_numba = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")

K_LEAD = gain_matrix([-4.0, -3.0])
K_FOLL = gain_matrix([-1.0, -2.5])  # kp = 1, kd = 2.5: kd² ≥ 4kp, as leader-predecessor needs
POLICIES = {
    "constant": SpacingPolicy(),
    "headway": SpacingPolicy("headway", headway=0.6),
    "cacc": SpacingPolicy("cacc", headway=0.5),
    "cacc-delayed": SpacingPolicy("cacc", headway=0.5, comm_delay=0.15),
    "leader-predecessor": SpacingPolicy("leader-predecessor", c1=0.4),
}


@dataclass(frozen=True)
class TurningOffsets:
    """A stand-in for body-frame offsets: ``d(t) = R(ψ(t)) d_b``, ψ = ψ₀ + Ω t + a sin(ν t)."""

    body: np.ndarray
    rate: float = 0.0
    wobble: float = 0.0
    wobble_rate: float = 1.0
    psi0: float = 0.0
    feedforward = True

    @property
    def n_followers(self) -> int:
        return len(self.body)

    def _angle(self, t):
        t = np.asarray(t, dtype=float)
        s, c = np.sin(self.wobble_rate * t), np.cos(self.wobble_rate * t)
        return (self.psi0 + self.rate * t + self.wobble * s, self.rate + self.wobble * self.wobble_rate * c,
                -self.wobble * self.wobble_rate ** 2 * s)

    def _rotated(self, t):
        psi, dpsi, ddpsi = self._angle(t)
        c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
        bx, by = np.asarray(self.body)[:, 0], np.asarray(self.body)[:, 1]
        d = np.stack((c * bx - s * by, s * bx + c * by), axis=-1)
        jd = np.stack((-d[..., 1], d[..., 0]), axis=-1)  # J d, J the quarter turn
        return d, jd, dpsi[..., None, None], ddpsi[..., None, None]

    def evaluate(self, t):
        d, jd, dpsi, _ = self._rotated(t)
        return d, dpsi * jd

    def acceleration(self, t):
        d, jd, dpsi, ddpsi = self._rotated(t)
        return ddpsi * jd - dpsi ** 2 * d


def _chain(n, policy, reference=None, offsets=None, robust=True, **kw):
    """A platoon of n robots; the followers' robust term on (not for cacc)."""
    rho = 0.0 if (not robust or policy.policy == "cacc") else 0.05
    P = np.array([[1.2, 0.4], [0.4, 0.9]])
    BtP = np.hstack((P[1, 0] * np.eye(2), P[1, 1] * np.eye(2)))
    return PlatoonLoop(reference=reference or circle(3.0, 0.1), offsets=offsets or ConstantOffsets(
        predecessor_offsets(column(n, 0.8, math.pi / 2))), K=np.stack([K_LEAD] + [K_FOLL] * (n - 1)),
        BtP=np.stack([np.zeros((2, 4))] + [BtP] * (n - 1)), rho=np.array([0.0] + [rho] * (n - 1)),
        layer=np.array([1.0] + [0.05] * (n - 1)), spacing=policy, **kw)


def _near_start(loop, batch, rng):
    """Robots near the reference's start in column, perturbed (every robot has work to do)."""
    return near_column(loop, batch, rng, speed_spread=0.05)


def _rel(a, b):
    return float(np.max(np.abs(a - b))) / max(float(np.max(np.abs(b))), 1e-300)


def _agree(ref, fast):
    assert fast.engine == "numba"
    assert ref.state.shape == fast.state.shape
    assert _rel(fast.state, ref.state) < 1e-12
    for name in ref.outputs:
        assert _rel(fast.outputs[name], ref.outputs[name]) < 1e-12, name
    for name in ref.counts:
        np.testing.assert_array_equal(fast.counts[name], ref.counts[name], err_msg=name)
    for name in ref.variation:
        assert _rel(fast.variation[name], ref.variation[name]) < 1e-12, name


def _both(loop, x0, noise=None, **kw):
    """The numpy and numba runs (a fresh noise stream each); the kernel on every thread it has where
    the step can use threads (the plan would pick by timing: the threaded code must run here)."""
    from cortege.simulator import threads

    ref = simulate(loop, x0, noise=None if noise is None else noise(), engine="numpy", **kw)
    with threads.forced(kernel.threads()):
        fast = simulate(loop, x0, noise=None if noise is None else noise(), engine="numba", **kw)
    if kernel.plan_threads(*x0.shape[:2], kernel.threads(), kernel.POLICY_CODES[loop.spacing.policy]) > 1:
        assert set(fast.threads) == {kernel.plan_threads(*x0.shape[:2], kernel.threads(),
                                                         kernel.POLICY_CODES[loop.spacing.policy])}
    return [ref, fast]


# --------------------------------------------------------------------------- numpy against the kernel
@needs_numba
@pytest.mark.parametrize("name", list(POLICIES))
@pytest.mark.parametrize("offsets", ["constant", "turning"])
def test_kernel_agrees_with_numpy_for_every_policy(name, offsets):
    n, batch = 5, 3
    rng = np.random.default_rng(11)
    off = None if offsets == "constant" else TurningOffsets(predecessor_offsets(column(n, 0.8, math.pi / 2)),
                                                            rate=0.1, wobble=0.3, wobble_rate=0.7)
    loop = _chain(n, POLICIES[name], offsets=off)
    assert loop.feedforward == (offsets == "turning")
    x0 = _near_start(loop, batch, rng)
    ref, fast = _both(loop, x0, dt=0.01, t_final=8.0, record_interval=0.1)
    _agree(ref, fast)
    assert ref.state.shape[-1] == (6 if POLICIES[name].policy == "cacc" else 4)
    assert np.max(np.abs(ref.outputs["e"][-1, :, 1:])) < np.max(np.abs(ref.outputs["e"][0, :, 1:]))  # it works


@needs_numba
@pytest.mark.parametrize("name", list(POLICIES))
def test_kernel_agrees_with_numpy_with_delay_noise_and_saturation(name):
    n, batch = 4, 3
    rng = np.random.default_rng(5)
    loop = _chain(n, POLICIES[name], saturation=Saturation(u_max=0.4, a_max=0.3, omega_max=0.6))
    x0 = _near_start(loop, batch, rng)
    x0[0, :, 3] = 0.0  # at rest: the v_min floor
    nz = UniformNoise([-1e-3] * 4, [1e-3] * 4)
    ref, fast = _both(loop, x0, noise=lambda: NoiseStream(nz, np.random.default_rng(3), (batch, n)), dt=0.01,
                      t_final=10.0, record_interval=0.1, delay=SinusoidalDelay(0.15, 0.1, 2.0))
    _agree(ref, fast)
    assert ref.counts["u_max"].sum() > 0 and ref.counts["a_max"].sum() > 0


@needs_numba
@pytest.mark.parametrize("name", ["headway", "cacc", "cacc-delayed", "leader-predecessor"])
@pytest.mark.parametrize("batch", [1, 3])
def test_kernel_threaded_path_agrees_on_a_long_chain(name, batch):
    """≥ PARALLEL_FROM points: cacc splits the chain over threads (halo starting at a leader);
    leader-predecessor splits on batch members only (one member: one thread)."""
    n = max(kernel.PARALLEL_FROM + 44, 300)
    rng = np.random.default_rng(2)
    off = TurningOffsets(predecessor_offsets(column(n, 0.8, 0.0)), wobble=0.1, wobble_rate=0.5)
    loop = _chain(n, POLICIES[name], reference=Ramp((0.5, 0.0)), offsets=off)
    x0 = _near_start(loop, batch, rng)
    nz = UniformNoise([-1e-3] * 4, [1e-3] * 4)
    ref, fast = _both(loop, x0, noise=lambda: NoiseStream(nz, np.random.default_rng(1), (batch, n)), dt=0.01,
                      t_final=3.0, record_interval=0.5, delay=SinusoidalDelay(0.15, 0.1, 2.0))
    _agree(ref, fast)


@needs_numba
def test_kernel_chunks_starting_anywhere_in_a_member():
    """8 threads over 29 members × 9 robots: chunk boundaries fall on robots 2–8 of a member, so
    cacc's halo has to start at the member's leader (a stage pass that would start at robot 2
    backs off to robot 1) and leader-predecessor splits on members.  Run in a subprocess, where
    NUMBA_NUM_THREADS can be raised before numba starts."""
    code = textwrap.dedent('''
        import numpy as np
        from cortege.simulator import kernel, simulate
        from cortege.signals.delay import SinusoidalDelay
        from cortege.signals.noise import NoiseStream, UniformNoise
        from tests.simulator.test_spacing import POLICIES, _agree, _both, _chain, _near_start
        assert kernel.threads() == 8 and kernel.threads_for(29 * 9, 8) == 8
        for name in ("cacc", "cacc-delayed", "leader-predecessor", "headway"):
            loop = _chain(9, POLICIES[name])
            x0 = _near_start(loop, 29, np.random.default_rng(3))
            nz = UniformNoise([-1e-3] * 4, [1e-3] * 4)
            ref, fast = _both(loop, x0, noise=lambda: NoiseStream(nz, np.random.default_rng(1), (29, 9)), dt=0.01,
                              t_final=2.0, record_interval=0.5, delay=SinusoidalDelay(0.15, 0.1, 2.0))
            _agree(ref, fast)
        print("ok")
    ''')
    env = dict(os.environ, NUMBA_NUM_THREADS="8")
    root = Path(__file__).parents[2]
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-3000:]


@needs_numba
@pytest.mark.parametrize("name", list(POLICIES))
def test_one_kernel_step_from_random_states(name):
    """One step from arbitrary states (any heading, negative speeds, below v_min), filter
    states given explicitly for cacc: the kernel's inlined laws are the numpy loop's."""
    rng = np.random.default_rng(7)
    loop = _chain(3, POLICIES[name], offsets=TurningOffsets(rng.normal(size=(2, 2)), rate=0.3, wobble=0.2))
    x0 = np.concatenate((rng.normal(size=(6, 3, 2)), rng.uniform(-np.pi, np.pi, (6, 3, 1)),
                         rng.uniform(-1.0, 1.0, (6, 3, 1))), axis=-1)
    if loop.state_size == 6:
        x0 = np.concatenate((x0, rng.normal(size=(6, 3, 2))), axis=-1)
    ref, fast = _both(loop, x0, dt=0.01, t_final=0.01)
    _agree(ref, fast)


# --------------------------------------------------------------------------- behaviour
def _equilibrium_column(loop, n, speed, h):
    """A column moving along +x at ``speed``, each follower at the policy's equilibrium gap
    d + h·v behind its predecessor (the offsets d point backwards)."""
    d = loop.offsets.offsets
    x = np.concatenate(([0.0], np.cumsum(d[:, 0] - h * speed)))
    return np.column_stack((x, np.zeros(n), np.zeros(n), np.full(n, speed)))[None]


@pytest.mark.parametrize("name", ["headway", "cacc", "cacc-delayed"])
@pytest.mark.parametrize("engine", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_equilibrium_start_stays_at_zero_error_on_a_straight_reference(name, engine):
    n, speed = 6, 0.7
    policy = POLICIES[name]
    loop = _chain(n, policy, reference=Ramp((speed, 0.0)),
                  offsets=ConstantOffsets(predecessor_offsets(column(n, 0.8, 0.0))))
    x0 = _equilibrium_column(loop, n, speed, policy.headway)
    traj = simulate(loop, x0, dt=0.01, t_final=20.0, record_interval=0.5, engine=engine)
    e = traj.outputs["e"]
    assert np.max(np.abs(e[0])) < 1e-14, "the equilibrium start has e(0) = 0"
    assert np.max(np.abs(e)) < 1e-12, np.max(np.abs(e))
    assert np.max(np.abs(traj.outputs["u"])) < 1e-12
    if loop.state_size == 6:  # the filter states start, and stay, at rest
        assert np.max(np.abs(traj.state[..., 4:])) < 1e-12


def test_without_the_headway_gap_the_headway_chain_moves():
    """The same start is not an equilibrium of constant spacing's headway-free error: e(0) ≠ 0
    for headway when the gap lacks h·v (the recorded error is the one the law uses)."""
    n, speed, h = 3, 0.7, 0.6
    loop = _chain(n, POLICIES["headway"], reference=Ramp((speed, 0.0)),
                  offsets=ConstantOffsets(predecessor_offsets(column(n, 0.8, 0.0))))
    x0 = _equilibrium_column(loop, n, speed, 0.0)
    traj = simulate(loop, x0, dt=0.01, t_final=0.1, engine="numpy")
    np.testing.assert_allclose(traj.outputs["e"][0, 0, 1:, 0], h * speed, rtol=1e-12)


def _amplitude(t, y, omega):
    """Amplitude of the ω-component of y(t) by least squares on (cos ωt, sin ωt, 1)."""
    A = np.column_stack((np.cos(omega * t), np.sin(omega * t), np.ones_like(t)))
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


@pytest.mark.parametrize("theta", [0.0, 0.2])
def test_cacc_string_transfer_matches_the_filter(theta):
    """A linear small-signal chain (the feedback linearisation (2.5) is exact for v > v_min): a
    leader disturbance A sin ωt along the motion; the measured ratio of ‖uᵢ‖'s amplitude between
    consecutive followers is |Γ(jω)|, Γ = (kp + kd s + s² e^{−θs}) / ((hs + 1)(s² + kd s + kp))
    — for θ = 0, 1/(1 + jωh) whatever K."""
    n, speed, h, omega, amp = 5, 1.0, 0.5, 1.0, 0.05
    policy = SpacingPolicy("cacc", headway=h, comm_delay=theta)
    reference = Sum((Ramp((speed, 0.0)), Harmonic((amp, 0.0), (omega, omega), phase=(-math.pi / 2, 0.0))))
    loop = _chain(n, policy, reference=reference, offsets=ConstantOffsets(predecessor_offsets(column(n, 0.8, 0.0))))
    x0 = _equilibrium_column(loop, n, speed + amp * omega, h)  # every robot with the reference's velocity
    traj = simulate(loop, x0, dt=0.01, t_final=80.0, record_interval=0.02, engine="numpy")
    late = traj.time >= 40.0
    u = np.linalg.norm(traj.outputs["u"][late, 0], axis=-1)
    ux = traj.outputs["u"][late, 0, :, 0]
    amps = np.array([_amplitude(traj.time[late], ux[:, i], omega) for i in range(n)])
    assert np.allclose(np.max(u, axis=0), amps, rtol=0.02)  # ‖uᵢ‖ is |uᵢ,x|: the motion stays on the line
    kp, kd = 1.0, 2.5
    s = 1j * omega
    gamma = abs((kp + kd * s + s * s * np.exp(-theta * s)) / ((h * s + 1) * (s * s + kd * s + kp)))
    if theta == 0.0:
        assert gamma == pytest.approx(1 / math.sqrt(1 + (omega * h) ** 2), rel=1e-12)
    ratios = amps[2:] / amps[1:-1]  # follower → next follower
    np.testing.assert_allclose(ratios, gamma, rtol=0.02)
    assert amps[1] / amps[0] == pytest.approx(gamma, rel=0.02)  # the leader's u¹ = a_r feeds follower 2 alike


def _leader_predecessor_rhs(loop, t, X):
    """An independent, per-robot statement of the leader-predecessor chain (no robust term):
    uᵢ = (1 − C1)uᵢ₋₁ + C1u¹ + k1 e_p + (k2 + C1q)e_v − C1q(vᵢ − v¹)."""
    n = X.shape[0]
    pos, vel, acc = loop.reference.evaluate(t)
    d, _ = loop.offsets.evaluate(t)
    c1 = loop.spacing.c1
    k1, k2 = K_FOLL[0, 0], K_FOLL[0, 2]
    kp, kd = -k1, -k2
    q = (kd + math.sqrt(kd * kd - 4 * kp)) / 2
    v = planar_velocity(X)
    out = np.zeros_like(X)
    u = np.zeros((n, 2))
    for i in range(n):
        if i == 0:
            u[0] = K_LEAD @ np.concatenate((X[0, :2] - pos, v[0] - vel)) + acc
        else:
            ep, ev = X[i, :2] - X[i - 1, :2] - d[i - 1], v[i] - v[i - 1]
            u[i] = (1 - c1) * u[i - 1] + c1 * u[0] + k1 * ep + (k2 + c1 * q) * ev - c1 * q * (v[i] - v[0])
        th, sp = X[i, 2], X[i, 3]
        a = math.cos(th) * u[i, 0] + math.sin(th) * u[i, 1]
        w = (math.cos(th) * u[i, 1] - math.sin(th) * u[i, 0]) / sp
        out[i] = [v[i, 0], v[i, 1], w, a]
    return out


@pytest.mark.parametrize("c1", [0.0, 0.4])
def test_leader_predecessor_is_the_per_robot_law(c1):
    """The vectorised recurrence (lfilter along the chain) against a per-robot loop integrated
    by solve_ivp.  C1 = 0 (outside the policy's 0 < C1 < 1, set here by hand) leaves
    uᵢ = uᵢ₋₁ + K eᵢ: constant spacing with the predecessor's acceleration fed forward."""
    n = 4
    policy = SpacingPolicy("leader-predecessor", c1=0.4)
    object.__setattr__(policy, "c1", c1)  # C1 = 0 is refused by SpacingPolicy; the law itself is defined there
    loop = _chain(n, policy, robust=False)
    x0 = _near_start(loop, 1, np.random.default_rng(4))
    traj = simulate(loop, x0, dt=0.005, t_final=10.0, record_interval=0.5, engine="numpy")
    ref = solve_ivp(lambda t, s: _leader_predecessor_rhs(loop, t, s.reshape(n, 4)).ravel(), (0, 10.0),
                    x0[0].ravel(), t_eval=traj.time, rtol=1e-11, atol=1e-12, method="DOP853")
    np.testing.assert_allclose(traj.state[:, 0].reshape(len(traj.time), -1), ref.y.T, atol=1e-8)


@dataclass(frozen=True)
class WobblingOffset:
    """World-frame offsets (no feed-forward) with follower 2's offset wobbling, A sin ωt along x:
    a disturbance that enters the chain at robot 2."""

    base: np.ndarray
    amplitude: float
    omega: float

    @property
    def n_followers(self) -> int:
        return len(self.base)

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        d = np.broadcast_to(self.base, t.shape + self.base.shape).copy()
        dd = np.zeros_like(d)
        d[..., 0, 0] += self.amplitude * np.sin(self.omega * t)
        dd[..., 0, 0] = self.amplitude * self.omega * np.cos(self.omega * t)
        return d, dd


def test_leader_predecessor_spacing_errors_follow_its_transfer():
    """A disturbance entering at robot 2 propagates with the leader-predecessor law's
    spacing-error transfer G(s) = ((1 − C1)s² + (kd − C1q)s + kp)/(s² + kd s + kp) from robot 4 on
    (the certifier's correction: robot 3's link is −C1 s/(s + q′))."""
    n, speed, omega, amp, c1 = 7, 0.8, 1.0, 0.05, 0.4
    offsets = WobblingOffset(predecessor_offsets(column(n, 0.8, 0.0)), amp, omega)
    loop = _chain(n, SpacingPolicy("leader-predecessor", c1=c1), reference=Ramp((speed, 0.0)), offsets=offsets,
                  robust=False)
    x0 = _equilibrium_column(_chain(n, SpacingPolicy(), offsets=ConstantOffsets(offsets.base)), n, speed, 0.0)
    traj = simulate(loop, x0, dt=0.01, t_final=80.0, record_interval=0.02, engine="numpy")
    late = traj.time >= 40.0
    amps = np.array([_amplitude(traj.time[late], traj.outputs["e"][late, 0, i, 0], omega) for i in range(n)])
    kp, kd = 1.0, 2.5
    q = (kd + math.sqrt(kd * kd - 4 * kp)) / 2
    s = 1j * omega
    G = abs(((1 - c1) * s * s + (kd - c1 * q) * s + kp) / (s * s + kd * s + kp))
    assert G < 1
    np.testing.assert_allclose(amps[4:] / amps[3:-1], G, rtol=0.02)  # robots 5, 6, 7 over 4, 5, 6
    np.testing.assert_allclose(amps[3] / amps[2], G, rtol=0.02)  # robot 4 over robot 3


@pytest.mark.parametrize("engine", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_leader_predecessor_with_c1_zero_and_one_follower_is_constant_spacing(engine):
    """With C1 = 0 the law is uᵢ = uᵢ₋₁ + K eᵢ; for one follower behind a leader that sits on
    a straight constant-speed reference u¹ = 0, so it is constant spacing exactly."""
    policy = SpacingPolicy("leader-predecessor", c1=0.4)
    object.__setattr__(policy, "c1", 0.0)
    off = ConstantOffsets([[-0.8, 0.0]])
    lp = _chain(2, policy, reference=Ramp((0.6, 0.0)), offsets=off)
    const = _chain(2, SpacingPolicy(), reference=Ramp((0.6, 0.0)), offsets=off)
    x0 = np.array([[[0.0, 0.0, 0.0, 0.6], [-1.1, 0.2, 0.3, 0.5]]])
    a, b = (simulate(loop, x0, dt=0.01, t_final=10.0, record_interval=0.1, engine=engine) for loop in (lp, const))
    assert np.max(np.abs(a.state - b.state)) <= 1e-13 * np.max(np.abs(b.state))
    for name in ("e", "u", "u_robust"):
        assert np.max(np.abs(a.outputs[name] - b.outputs[name])) <= 1e-13, name


@pytest.mark.parametrize("engine", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_turning_formation_keeps_zero_error_with_feedforward(engine):
    """Offsets turning with the reference (d = R(Ωt) d_b on a circle of rate Ω), the chain
    started in formation with the formation's velocities: with the leader's broadcast and the
    feed-forward (ḋ in e_v, d̈ and its sums along the chain in u) leader-predecessor keeps every
    error at zero; without the feed-forward it does not."""
    n, radius, rate = 5, 4.0, 0.2
    ref = circle(radius, rate)
    body = predecessor_offsets(column(n, 0.8, math.pi))  # behind the leader, in its body frame
    turning = TurningOffsets(body, rate=rate, psi0=math.pi / 2)  # the circle's heading at t = 0
    pos, vel, _ = ref.evaluate(0.0)
    d, dd = turning.evaluate(0.0)
    p = pos + np.vstack((np.zeros(2), np.cumsum(d, axis=0)))
    v = vel + np.vstack((np.zeros(2), np.cumsum(dd, axis=0)))
    x0 = np.column_stack((p, np.arctan2(v[:, 1], v[:, 0]), np.hypot(v[:, 0], v[:, 1])))[None]
    policy = POLICIES["leader-predecessor"]
    traj = simulate(_chain(n, policy, reference=ref, offsets=turning), x0, dt=0.01, t_final=30.0,
                    record_interval=0.5, engine=engine)
    assert np.max(np.abs(traj.outputs["e"])) < 1e-9
    assert np.max(np.abs(traj.outputs["u_robust"])) < 1e-7

    @dataclass(frozen=True)
    class WorldFrame:  # the same offsets, without the attribute: the thesis's treatment (ḋ is a forcing)
        inner: TurningOffsets
        n_followers = n - 1

        def evaluate(self, t):
            return self.inner.evaluate(t)

    plain = simulate(_chain(n, policy, reference=ref, offsets=WorldFrame(turning)), x0, dt=0.01, t_final=30.0,
                     record_interval=0.5, engine=engine)
    assert np.max(np.abs(plain.outputs["e"])) > 1e-2


def test_constant_spacing_with_feedforward_keeps_one_follower_in_a_turning_formation():
    """Constant spacing, a leader on a straight line and an offset that turns: ḋ in e_v and d̈
    in u keep the follower on its (moving) offset exactly; without them it lags."""
    ref = Ramp((0.5, 0.0))
    turning = TurningOffsets(np.array([[-1.0, 0.0]]), wobble=0.6, wobble_rate=0.8)
    d, dd = turning.evaluate(0.0)
    x0 = np.array([[[0.0, 0.0, 0.0, 0.5], [d[0, 0], d[0, 1], math.atan2(dd[0, 1], 0.5 + dd[0, 0]),
                                           math.hypot(0.5 + dd[0, 0], dd[0, 1])]]])
    traj = simulate(_chain(2, SpacingPolicy(), reference=ref, offsets=turning), x0, dt=0.01, t_final=20.0,
                    record_interval=0.1, engine="numpy")
    assert np.max(np.abs(traj.outputs["e"])) < 1e-9


# --------------------------------------------------------------------------- the constant policy is today's loop
def test_constant_policy_is_the_default_and_the_plain_loop():
    loop = _chain(3, SpacingPolicy())
    default = PlatoonLoop(loop.reference, loop.offsets, loop.K, loop.BtP, loop.rho, loop.layer)
    assert default.spacing == SpacingPolicy() and default._plain and default.state_size == 4
    assert len(default.exogenous(np.array([0.0, 0.1]))) == 4  # no feed-forward rows: today's exogenous


# --------------------------------------------------------------------------- the state and its start
def test_cacc_filter_states_start_at_the_predecessors_broadcast():
    """On a circle the leader starts accelerating: each filter starts at its predecessor's
    broadcast u¹(0) = K¹e¹(0) + a_r(0) (+ the d̈ sums with feed-forward)."""
    n = 4
    loop = _chain(n, POLICIES["cacc"])
    x0 = _near_start(loop, 2, np.random.default_rng(0))
    X = loop.initial_state(x0)
    pos, vel, acc = loop.reference.evaluate(0.0)
    e1 = np.concatenate((x0[:, 0, :2] - pos, planar_velocity(x0[:, 0]) - vel), axis=-1)
    u1 = e1 @ K_LEAD.T + acc
    np.testing.assert_allclose(X[:, 1:, 4:], np.broadcast_to(u1[:, None], (2, n - 1, 2)), rtol=1e-14)
    np.testing.assert_array_equal(X[:, 0, 4:], 0.0)
    np.testing.assert_array_equal(X[..., :4], x0)
    traj = simulate(loop, x0, dt=0.01, t_final=0.1, engine="numpy")
    np.testing.assert_array_equal(traj.state[0], X)


def test_policy_refusals_name_what_to_change():
    with pytest.raises(ValueError, match="robust term.*cacc"):
        _chain(3, POLICIES["cacc"], robust=True).__class__(
            circle(), ConstantOffsets([[1.0, 0.0], [1.0, 0.0]]), np.stack([K_LEAD] * 3), np.zeros((3, 2, 4)),
            np.array([0.0, 0.1, 0.1]), np.ones(3), spacing=POLICIES["cacc"])
    with pytest.raises(ValueError, match="kd² ≥ 4 kp"):
        _chain(3, POLICIES["leader-predecessor"]).__class__(
            circle(), ConstantOffsets([[1.0, 0.0], [1.0, 0.0]]), np.stack([gain_matrix([-4.0, -1.0])] * 3),
            np.zeros((3, 2, 4)), np.zeros(3), np.ones(3), spacing=POLICIES["leader-predecessor"])
    with pytest.raises(ValueError, match=r"\[k1 I, k2 I\]"):
        leader_predecessor_gains(np.arange(8.0).reshape(2, 4), 0.5)
    with pytest.raises(ValueError, match="acceleration"):
        @dataclass(frozen=True)
        class NoAcceleration:
            feedforward = True
            n_followers = 2

            def evaluate(self, t):
                return np.zeros((2, 2)), np.zeros((2, 2))

        _chain(3, SpacingPolicy(), offsets=NoAcceleration())


def test_dataset_records_the_filter_state():
    from cortege.io import to_dataset

    loop = _chain(3, POLICIES["cacc-delayed"])
    traj = simulate(loop, _near_start(loop, 2, np.random.default_rng(1)), dt=0.01, t_final=1.0,
                    record_interval=0.1, engine="numpy")
    ds = to_dataset(traj)
    for k, axis in enumerate("xy"):
        var = ds[f"u_filter_{axis}"]
        assert var.attrs["units"] == "m s-2" and "CACC" in var.attrs["long_name"]
        np.testing.assert_array_equal(var.values, traj.state[..., 4 + k])
    assert "u_filter_x" not in to_dataset(simulate(_chain(3, SpacingPolicy()), traj.state[0, ..., :4], dt=0.01,
                                                   t_final=0.1, engine="numpy"))
