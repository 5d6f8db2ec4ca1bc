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


# the uniforms at which the quantile is hardest: 0, the smallest and largest doubles rng.random
# draws (k·2⁻⁵³), the median and its neighbours, and deep into both tails
EDGE_U = np.array([0.0, 1e-300, 1e-20, 2.0 ** -53, 1e-12, 1e-6, 1e-3, 0.25, 0.5 - 2.0 ** -53, 0.5, 0.5 + 2.0 ** -53,
                   0.75, 1 - 1e-3, 1 - 1e-6, 1 - 1e-12, 1 - 2.0 ** -53, 1.0])


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("clip", [0.05, 0.5, 1.5, 3.0, 6.0, 10.0])  # 10: the largest clip the model allows
def test_truncnorm_ppf_matches_scipy_on_the_same_uniforms(clip, compiled):
    from cortege.signals import _ppf
    from cortege.signals.noise import truncnorm_ppf

    if compiled and not _ppf.AVAILABLE:
        pytest.skip("numba not installed")
    u = np.concatenate((EDGE_U, np.random.default_rng(11).random(20000)))
    z = truncnorm_ppf(u, clip, compiled=compiled)
    ref = stats.truncnorm.ppf(u, -clip, clip)
    # round-off: |Δz| ≤ 1e-14·max(1, |z|) (measured ≤ 2.3e-15; relative error is unbounded only at the
    # median, z ≈ 0, where the quantile is ill-conditioned and scipy's own value carries 1e-16 absolute)
    np.testing.assert_allclose(z, ref, rtol=1e-14, atol=1e-14)
    edge = z[:EDGE_U.size]
    assert np.all(np.abs(z) <= clip)  # the support, exactly
    assert np.all(np.diff(edge) >= -1e-15)  # monotone through the median and the tails, to round-off  # monotone through the median and the tails


def test_truncnorm_ppf_paths_agree_and_write_in_place():
    from cortege.signals import _ppf
    from cortege.signals.noise import truncnorm_ppf

    u = np.random.default_rng(12).random((300, 4))
    loc, scale = np.array([1e-3, 0.0, -2e-3, 5.0]), np.array([1e-5, 1.0, 2e-4, 0.0])
    a = truncnorm_ppf(u, 2.5, loc, scale, compiled=False)
    ref = loc + scale * stats.truncnorm.ppf(u, -2.5, 2.5)
    assert np.all(np.abs(a - ref) <= 1e-14 * (np.abs(ref) + scale))  # round-off of loc + scale·z
    if _ppf.AVAILABLE:
        b = u.copy()
        assert truncnorm_ppf(b, 2.5, loc, scale, out=b, compiled=True) is b
        assert np.all(np.abs(b - a) <= 1e-14 * (np.abs(a) + scale))
        # the threaded pass (large arrays) gives the serial pass's values exactly
        big = np.random.default_rng(13).random((_ppf.PARALLEL_FROM // 4 + 5, 4))
        whole = truncnorm_ppf(big, 2.5, loc, scale, compiled=True)
        parts = np.concatenate([truncnorm_ppf(p, 2.5, loc, scale, compiled=True) for p in np.array_split(big, 8)])
        np.testing.assert_array_equal(whole, parts)


@pytest.mark.parametrize("clip", [1.5, 10.0])
def test_gaussian_sample_is_the_truncated_law(clip):
    m = TruncatedGaussianNoise([1e-3, -2e-3], [1e-3, 5e-4], clip=clip)
    # the same stream as scipy's quantile of the same uniforms
    d = m.sample(np.random.default_rng(4), (40, 3))
    u = np.random.default_rng(4).random((40, 3, 4))
    ref = m.mean + m.std * stats.truncnorm.ppf(u, -clip, clip)
    assert np.all(np.abs(d - ref) <= 1e-14 * (np.abs(ref) + m.std))
    # Kolmogorov–Smirnov against the law, per component
    d = m.sample(np.random.default_rng(5), (100000,))
    for j in range(4):
        law = stats.truncnorm(-clip, clip, loc=m.mean[j], scale=m.std[j])
        assert stats.kstest(d[:, j], law.cdf).pvalue > 1e-3
    # the tails: the count beyond 1.2σ is binomial with the truncated law's probability
    z = (d - m.mean) / m.std
    p = 2 * stats.norm.sf(1.2) / (1 - 2 * stats.norm.sf(clip)) - (2 * stats.norm.sf(clip) / (1 - 2 * stats.norm.sf(clip)))
    n = z.size
    assert abs(np.sum(np.abs(z) > 1.2) - n * p) < 5 * np.sqrt(n * p * (1 - p))
