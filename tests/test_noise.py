import numpy as np
import pytest
from scipy import stats

from cortege.design.noise import steady_offset
from cortege.model import state_from_planar
from cortege.signals.noise import DiscNoise, NoiseStream, TruncatedGaussianNoise, UniformNoise
from cortege.signals.references import Ramp
from cortege.simulator import TrackingLoop, simulate

EX22 = UniformNoise([0, 0, 0, 0], [2e-5, 2e-5, 1e-3, 1e-3])


def test_uniform_noise_bounds_match_the_thesis_example():
    assert EX22.delta_p == pytest.approx(2 * (2e-5) ** 2)
    assert EX22.delta_v == pytest.approx(2 * (1e-3) ** 2)
    d = EX22.sample(np.random.default_rng(0), (20000,))
    assert np.all(d >= EX22.low) and np.all(d <= EX22.high)
    np.testing.assert_allclose(d.mean(axis=0), EX22.mean, rtol=0.02)


@pytest.mark.parametrize("model", [EX22, TruncatedGaussianNoise([1e-3, -2e-3], [1e-3, 5e-4], clip=2.0),
                                   DiscNoise(1e-3, 2e-3, mean=[1e-3, 0, 0, 1e-3])])
def test_sup_over_the_support_dominates_every_draw(model):
    rng = np.random.default_rng(1)
    d = model.sample(rng, (50000,))
    L = rng.normal(size=(2, 4))
    Q = L.T @ L + np.eye(4)
    assert np.max(np.linalg.norm(d @ L.T, axis=-1)) <= model.sup_norm(L) * (1 + 1e-12)
    assert np.max(np.einsum("ki,ij,kj->k", d, Q, d)) <= model.sup_quadratic(Q) * (1 + 1e-12)
    assert np.max(np.sum(d[:, :2] ** 2, axis=-1)) <= model.delta_p * (1 + 1e-12)
    assert np.max(np.sum(d[:, 2:] ** 2, axis=-1)) <= model.delta_v * (1 + 1e-12)


def test_box_sup_is_attained_at_a_vertex():
    # a convex function on a box is maximised at a vertex: sup equals the best vertex exactly
    Q = np.diag([1.0, 2.0, 3.0, 4.0])
    assert EX22.sup_quadratic(Q) == pytest.approx(1 * 4e-10 + 2 * 4e-10 + 3e-6 + 4e-6)


def test_truncated_gaussian_has_the_truncated_law():
    m = TruncatedGaussianNoise([0.0, 0.0], [1.0, 2.0], clip=1.5)
    d = m.sample(np.random.default_rng(2), (200000,))
    assert np.all(np.abs(d[:, :2]) <= 1.5) and np.all(np.abs(d[:, 2:]) <= 3.0)
    expected = stats.truncnorm.std(-1.5, 1.5) * np.array([1, 1, 2, 2])
    np.testing.assert_allclose(d.std(axis=0), expected, rtol=0.01)


def test_disc_noise_stays_in_its_discs():
    m = DiscNoise(0.1, 0.2)
    d = m.sample(np.random.default_rng(3), (10000,))
    assert np.linalg.norm(d[:, :2], axis=-1).max() <= 0.1 and np.linalg.norm(d[:, 2:], axis=-1).max() <= 0.2
    # uniform in the disc: P(r < R/2) = 1/4
    assert np.mean(np.linalg.norm(d[:, :2], axis=-1) < 0.05) == pytest.approx(0.25, abs=0.02)


@pytest.mark.parametrize("bad, match", [
    (lambda: UniformNoise([0, 0], [1, -1]), "high < low"),
    (lambda: UniformNoise([0, 0, 0], [1, 1, 1]), "4 finite numbers"),
    (lambda: TruncatedGaussianNoise([0, 0], [-1, 0]), "std"),
    (lambda: TruncatedGaussianNoise([0, 0], [1, 1], clip=0.0), "clip"),
    (lambda: DiscNoise(-1.0, 0.0), "position_radius"),
])
def test_bad_noise_parameters_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        bad()


def test_stream_does_not_depend_on_blocking_and_holds_samples():
    def draw(blocks, hold):
        s = NoiseStream(EX22, np.random.default_rng(5), (3, 2), hold)
        out, k = [], 0
        for m in blocks:
            out.append(s.block(k, m))
            k += m
        return np.concatenate(out)

    a = draw([40], 1)
    b = draw([7, 1, 13, 19], 1)
    np.testing.assert_array_equal(a, b)
    h = draw([5, 11, 24], 4)
    np.testing.assert_array_equal(h, draw([40], 4))
    assert np.all(h[0:4] == h[0]) and np.any(h[4] != h[3])
    np.testing.assert_array_equal(h[::4], a[:10])  # one draw per hold interval, same stream


def test_constant_noise_drives_the_robot_to_the_analytic_offset():
    # Noise with low == high is a constant δ: on a ramp the closed loop (2.24) is linear and
    # exact, so the robot must settle at e = −(A+BK)⁻¹BKδ.
    delta = np.array([2e-3, -1e-3, 5e-3, 3e-3])
    K = np.hstack((-1.6724 * np.eye(2), -0.7615 * np.eye(2)))
    ref = Ramp(velocity=(0.4, 0.4))
    x0 = state_from_planar(np.zeros(2), np.array([0.4, 0.4]))[None, None]
    noise = NoiseStream(UniformNoise(delta, delta), np.random.default_rng(0), (1, 1))
    traj = simulate(TrackingLoop(ref, K), x0, dt=0.01, t_final=60.0, noise=noise, record_interval=1.0)
    np.testing.assert_allclose(traj.outputs["e"][-1, 0, 0], steady_offset(K, delta), atol=1e-8)
    assert np.allclose(steady_offset(K, delta)[2:], 0.0)
