import numpy as np
import pytest

from cortege.analysis.comparison import error_from_level, feedback_gain_bound, lyapunov_comparison, position_factor, ultimate_level
from cortege.design import TrackingSpec, certify_gain, design_tracking, gain_from_pair


def test_feedback_gain_bound_is_the_worst_case_ratio():
    cert = design_tracking(TrackingSpec(0.3, 0.5, 1.0, 0.5))
    K, P = cert.K, cert.P
    c = feedback_gain_bound(K, P)
    e = np.random.default_rng(0).normal(size=(20000, 4))
    ratio = np.linalg.norm(e @ K.T, axis=1) / np.sqrt(np.einsum("ni,ij,nj->n", e, P, e))
    assert ratio.max() <= c * (1 + 1e-12)
    # attained by e = L⁻ᵀ z with z the top right-singular direction
    L = np.linalg.cholesky(P)
    _, _, vt = np.linalg.svd(np.linalg.solve(L, K.T).T)
    z = vt[0]
    e_star = np.linalg.solve(L.T, z)
    assert np.linalg.norm(K @ e_star) / np.sqrt(e_star @ P @ e_star) == pytest.approx(c, rel=1e-10)
    assert c <= 0.5 * (1 + 1e-6)  # Theorem 2.2: KᵀK ≺ η²P
    fac = position_factor(P)
    ep_ratio = np.sum(e[:, :2] ** 2, 1) / np.einsum("ni,ij,nj->n", e, P, e)
    assert ep_ratio.max() <= fac * (1 + 1e-12)


def test_constant_offsets_closed_form_and_ultimate_level():
    cert = certify_gain(gain_from_pair(-1.0, -1.5), TrackingSpec(0.4))
    t = np.linspace(0, 50, 101)
    W = lyapunov_comparison(t, 2.0, 0.4, cert.P, rho=0.3, layer=0.05)
    route2 = 2.0 * np.exp(-0.4 * t) + (0.5 * 0.3 * 0.05 / 0.4) * (1 - np.exp(-0.4 * t))
    assert np.all(W <= route2 + 1e-15)
    assert W[-1] == pytest.approx(ultimate_level(0.4, 0.3, 0.05), rel=1e-6)
    e, ep = error_from_level(W, cert.P)
    assert np.all(ep <= e * (1 + 1e-12))
    with pytest.raises(ValueError, match="increasing grid"):
        lyapunov_comparison(t[::-1], 1.0, 0.4, cert.P)
