"""Compiled truncated-normal quantiles for :func:`cortege.signals.noise.truncnorm_ppf` (numba, optional).

The same construction as the numpy path of ``truncnorm_ppf`` — ``±Φ⁻¹(Φ(−c) + min(u, 1 − u)·
(Φ(c) − Φ(−c)))`` with the sign of ``u − ½``, clipped to ``[−c, c]``, then ``loc + scale·z`` —
fused into one pass, with Φ⁻¹ on the lower half by Wichura's algorithm AS 241 (PPND16, Applied
Statistics 37 (1988) 477–484; relative accuracy about 1e-16, to p ≈ 1e-300).  ``scipy.special.ndtri``
spends ~37 ns per value below p = e⁻² (a third of the draws at clip = 3); AS 241 takes one log and
one sqrt there, so a value costs ~10 ns here against ~20 ns; from ``PARALLEL_FROM`` values on the
rows are spread over numba's threads (each value computed alone: the same values).  They agree with
the numpy path and with ``scipy.stats.truncnorm.ppf`` to round-off (a few 1e-16 absolute in z;
tests/test_noise.py).  Compiled code is cached on disk (``cache=True``) like the simulator's kernel.
"""

from __future__ import annotations

import math

try:  # optional extra, as for cortege.simulator.kernel
    from numba import njit, prange

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only without numba
    AVAILABLE = False

#: values from which the work is spread over numba's threads (below, starting them costs more)
PARALLEL_FROM = 1 << 16

if AVAILABLE:

    @njit(cache=True, inline="always", error_model="numpy")
    def _ndtri_lower(p):
        """Φ⁻¹(p) for 0 ≤ p ≤ ½ (AS 241, PPND16; the q > 0 half is never needed); −inf at p = 0."""
        q = p - 0.5
        if q > -0.425:
            r = 0.180625 - q * q
            return q * (((((((2509.0809287301226727 * r + 33430.575583588128105) * r + 67265.770927008700853) * r
                            + 45921.953931549871457) * r + 13731.693765509461125) * r + 1971.5909503065514427) * r
                         + 133.14166789178437745) * r + 3.387132872796366608) / (
                ((((((5226.495278852545561 * r + 28729.085735721942674) * r + 39307.89580009271061) * r
                    + 21213.794301586595867) * r + 5394.1960214247511077) * r + 687.1870074920579083) * r
                 + 42.313330701600911252) * r + 1.0)
        if p <= 0.0:
            return -math.inf
        r = math.sqrt(-math.log(p))
        if r <= 5.0:
            r -= 1.6
            return -((((((((7.7454501427834140764e-4 * r + 0.0227238449892691845833) * r
                           + 0.24178072517745061177) * r + 1.27045825245236838258) * r
                         + 3.64784832476320460504) * r + 5.7694972214606914055) * r
                       + 4.6303378461565452959) * r + 1.42343711074968357734) / (
                ((((((1.05075007164441684324e-9 * r + 5.475938084995344946e-4) * r + 0.0151986665636164571966) * r
                    + 0.14810397642748007459) * r + 0.68976733498510000455) * r + 1.6763848301838038494) * r
                 + 2.05319162663775882187) * r + 1.0))
        r -= 5.0
        return -((((((((2.01033439929228813265e-7 * r + 2.71155556874348757815e-5) * r
                       + 0.0012426609473880784386) * r + 0.026532189526576123093) * r
                     + 0.29656057182850489123) * r + 1.7848265399172913358) * r
                   + 5.4637849111641143699) * r + 6.6579046435011037772) / (
            ((((((2.04426310338993978564e-15 * r + 1.4215117583164458887e-7) * r + 1.8463183175100546818e-5) * r
                + 7.868691311456132591e-4) * r + 0.0148753612908506148525) * r + 0.13692988092273580531) * r
             + 0.59983220655588793769) * r + 1.0))

    @njit(cache=True, inline="always", error_model="numpy")
    def _z(x, tail, mass, c):
        """The truncated quantile at one probability x."""
        z = math.copysign(_ndtri_lower(min(x, 1.0 - x) * mass + tail), x - 0.5)
        return min(max(z, -c), c)

    @njit(cache=True, error_model="numpy")
    def truncnorm_ppf_into(u, tail, mass, c, loc, scale, out):
        """``out[i, j] = loc[j] + scale[j]·z(u[i, j])`` for 2-d ``u``/``out`` (may be the same array)
        and 1-d ``loc``/``scale`` of the row length; ``tail`` = Φ(−c), ``mass`` = Φ(c) − Φ(−c)."""
        n, w = u.shape
        for i in range(n):
            for j in range(w):
                out[i, j] = _z(u[i, j], tail, mass, c) * scale[j] + loc[j]

    @njit(cache=True, parallel=True, error_model="numpy")
    def truncnorm_ppf_into_parallel(u, tail, mass, c, loc, scale, out):
        """:func:`truncnorm_ppf_into` with the rows spread over numba's threads (the same values: each
        is computed on its own)."""
        n, w = u.shape
        for i in prange(n):
            for j in range(w):
                out[i, j] = _z(u[i, j], tail, mass, c) * scale[j] + loc[j]
