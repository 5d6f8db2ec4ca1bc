"""A fused, compiled RK4 step kernel (numba) for the tracking and platoon loops.

The numpy path of :func:`cortege.simulate.simulate` pays a fixed cost per array operation
per RK4 stage; at the thesis's sizes (1–3 robots) that overhead dominates.  This kernel
does a whole block of steps in one compiled call: RK4 over the nonlinear unicycle (2.1),
the errors (2.2)/(3.4)–(3.5), the laws (2.7)/(2.20)/(3.8)/(3.17)/(4.10), the boundary layer,
saturation, measurement noise (drawn by the same :class:`~cortege.noise.NoiseStream`),
the delay line (the same ring buffer and cubic Lagrange read as
:class:`~.history.DelayLine`), switching offsets (evaluated in numpy per block, like every
exogenous signal), decimated recording, counts and the total variation of u.  Above
``PARALLEL_FROM`` points the (batch, robot) points are split into one contiguous chunk per
thread, and each thread runs a whole RK4 step for its chunk: a follower needs its
predecessor at the same stage, so stage s is also evaluated on a halo of 4 − s points below
the chunk (identical values in per-stage buffers), and the state is double-buffered — one
parallel region per step.

It performs the numpy path's floating-point operations in the same order, so the two agree
to round-off (tests/simulate/test_kernel.py asserts 1e-12 relative on every shipped
scenario); the numpy path stays the reference.  numba is an optional extra
(``pip install cortege[fast]``); compiled code is cached on disk (``cache=True``), so only
the first run on a machine pays for compilation.
"""

from __future__ import annotations

import math

import numpy as np

try:  # optional extra
    import numba
    from numba import njit, prange

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only without numba
    AVAILABLE = False

# status codes returned by the kernel
OK, DIVERGED, DELAY_TOO_FAR = 0, 1, 2
#: batch × robots from which a stage is spread over threads (below, thread start-up costs more)
PARALLEL_FROM = 256

if AVAILABLE:

    @njit(cache=True, inline="always")
    def _read(buf, count, size, initial, dt, s, b, i, c):
        """DelayLine.read for one (batch, robot, component)."""
        x = s / dt
        if x <= 0.0:
            return initial[b, i, c], False
        if count < 4:
            j = math.floor(x)
            hi = max(count - 2, 0)
            j = min(max(j, 0), hi)
            if count == 1:
                return buf[0 % size, b, i, c], False
            w = x - j
            return (1 - w) * buf[int(j) % size, b, i, c] + w * buf[int(j + 1) % size, b, i, c], False
        fl = math.floor(x)
        if fl - 2 < count - size:
            return 0.0, True
        start = min(max(int(fl) - 1, 0), count - 4)
        u = x - start
        w0 = -(u - 1) * (u - 2) * (u - 3) / 6.0
        w1 = u * (u - 2) * (u - 3) / 2.0
        w2 = -u * (u - 1) * (u - 3) / 2.0
        w3 = u * (u - 1) * (u - 2) / 6.0
        out = 0.0
        out = out + w0 * buf[start % size, b, i, c]
        out = out + w1 * buf[(start + 1) % size, b, i, c]
        out = out + w2 * buf[(start + 2) % size, b, i, c]
        out = out + w3 * buf[(start + 3) % size, b, i, c]
        return out, False

    @njit(cache=True, inline="always")
    def _read_held(buf, count, size, dt, s, b, i, c):
        x = s / dt
        j = math.floor(x + 1e-9)
        j = min(max(j, 0), count - 1)
        if j < count - size:
            return 0.0, True
        return buf[int(j) % size, b, i, c], False

    @njit(cache=True)
    def _stage_range(lo, hi, Xs, kout, rec, t, jx, pred, ref, d_all, K, BtP, rho, layer, robust, u_max, a_max,
                     w_max, sat, v_min, noise, use_noise, j_noise, use_delay, dmask, taus, dbuf, dcount, dsize,
                     dinit, nbuf, dt, trig, d_row, full):
        """The right-hand side for points q = b·n + i in [lo, hi): dX into kout, and into rec
        (17 slots per point: dX, e, u, u_fb, u_rob, a, ω, then packed flags: u_max, a_max,
        omega_max clipped, outside the layer, delay read out of range)."""
        n = Xs.shape[1]
        rp0, rp1, rv0, rv1, ra0, ra1 = ref[jx, 0], ref[jx, 1], ref[jx, 2], ref[jx, 3], ref[jx, 4], ref[jx, 5]
        d = d_all[d_row]
        b = lo // n  # (b, i) of point q = b·n + i, stepped without a division per point
        i = lo - b * n
        for _ in range(lo, hi):
            tau_b = taus[jx, b]
            x, y, v = Xs[b, i, 0], Xs[b, i, 1], Xs[b, i, 3]
            c, s_ = trig[b, i, 0], trig[b, i, 1]
            vx, vy = trig[b, i, 2], trig[b, i, 3]
            p = pred[i]
            if p < 0:
                e0, e1, e2, e3 = x - rp0, y - rp1, vx - rv0, vy - rv1
            else:
                e0 = (x - Xs[b, p, 0]) - d[i, 0]
                e1 = (y - Xs[b, p, 1]) - d[i, 1]
                e2 = vx - trig[b, p, 2]
                e3 = vy - trig[b, p, 3]
            m0, m1, m2, m3 = e0, e1, e2, e3
            bad = False
            if use_delay and dmask[i]:
                sd = t - tau_b
                m0, f0 = _read(dbuf, dcount, dsize, dinit, dt, sd, b, i, 0)
                m1, f1 = _read(dbuf, dcount, dsize, dinit, dt, sd, b, i, 1)
                m2, f2 = _read(dbuf, dcount, dsize, dinit, dt, sd, b, i, 2)
                m3, f3 = _read(dbuf, dcount, dsize, dinit, dt, sd, b, i, 3)
                bad = f0 or f1 or f2 or f3
                if use_noise:
                    n0, g0 = _read_held(nbuf, dcount, dsize, dt, sd, b, i, 0)
                    n1, g1 = _read_held(nbuf, dcount, dsize, dt, sd, b, i, 1)
                    n2, g2 = _read_held(nbuf, dcount, dsize, dt, sd, b, i, 2)
                    n3, g3 = _read_held(nbuf, dcount, dsize, dt, sd, b, i, 3)
                    m0, m1, m2, m3 = m0 + n0, m1 + n1, m2 + n2, m3 + n3
                    bad = bad or g0 or g1 or g2 or g3
            elif use_noise:
                m0 = e0 + noise[j_noise, b, i, 0]
                m1 = e1 + noise[j_noise, b, i, 1]
                m2 = e2 + noise[j_noise, b, i, 2]
                m3 = e3 + noise[j_noise, b, i, 3]
            fb0 = K[i, 0, 0] * m0 + K[i, 0, 1] * m1 + K[i, 0, 2] * m2 + K[i, 0, 3] * m3
            fb1 = K[i, 1, 0] * m0 + K[i, 1, 1] * m1 + K[i, 1, 2] * m2 + K[i, 1, 3] * m3
            r0 = 0.0
            r1 = 0.0
            outside = False
            if robust:
                w0 = BtP[i, 0, 0] * m0 + BtP[i, 0, 1] * m1 + BtP[i, 0, 2] * m2 + BtP[i, 0, 3] * m3
                w1 = BtP[i, 1, 0] * m0 + BtP[i, 1, 1] * m1 + BtP[i, 1, 2] * m2 + BtP[i, 1, 3] * m3
                nrm = math.sqrt(w0 * w0 + w1 * w1)
                outside = nrm >= layer[i]
                coef = -(rho[i] / max(nrm, layer[i]))
                r0, r1 = coef * w0, coef * w1
            u0 = fb0 + r0
            u1 = fb1 + r1
            if p < 0:
                u0 = u0 + ra0
                u1 = u1 + ra1
            cu = False
            if u_max > 0.0:
                nu = math.sqrt(u0 * u0 + u1 * u1)
                if nu > u_max:
                    cu = True
                    sc = u_max / nu
                    u0, u1 = u0 * sc, u1 * sc
            a = c * u0 + s_ * u1
            veff = min(v, -v_min) if v < 0.0 else max(v, v_min)
            w = (c * u1 - s_ * u0) / veff
            ca = False
            cw = False
            if a_max > 0.0:
                ca = abs(a) > a_max
                a = min(max(a, -a_max), a_max)
            if w_max > 0.0:
                cw = abs(w) > w_max
                w = min(max(w, -w_max), w_max)
            if sat:
                u0 = c * a - v * s_ * w
                u1 = s_ * a + v * c * w
            kout[b, i, 0], kout[b, i, 1], kout[b, i, 2], kout[b, i, 3] = vx, vy, w, a
            if full:  # outputs and flags are only needed at stage 1 (recording, counts)
                rec[b, i, 0], rec[b, i, 1], rec[b, i, 2], rec[b, i, 3] = vx, vy, w, a
                rec[b, i, 4], rec[b, i, 5], rec[b, i, 6], rec[b, i, 7] = e0, e1, e2, e3
                rec[b, i, 8], rec[b, i, 9], rec[b, i, 10], rec[b, i, 11] = u0, u1, fb0, fb1
                rec[b, i, 12], rec[b, i, 13], rec[b, i, 14], rec[b, i, 15] = r0, r1, a, w
                rec[b, i, 16] = (1.0 if cu else 0.0) + (2.0 if ca else 0.0) + (4.0 if cw else 0.0) \
                    + (8.0 if outside else 0.0) + (16.0 if bad else 0.0)
            i += 1
            if i == n:
                i = 0
                b += 1

    @njit(cache=True)
    def _trig_range(X, a, kprev, Xs, trig, lo, hi):
        """Stage state ``Xs = X + a·kprev`` (``a = 0``: X itself) and its trig, for points in [lo, hi)."""
        n = Xs.shape[1]
        b = lo // n  # (b, i) of point q = b·n + i, stepped without a division per point
        i = lo - b * n
        for _ in range(lo, hi):
            if a == 0.0:
                for c in range(4):
                    Xs[b, i, c] = X[b, i, c]
            else:
                for c in range(4):
                    Xs[b, i, c] = X[b, i, c] + a * kprev[b, i, c]
            th, v = Xs[b, i, 2], Xs[b, i, 3]
            c, s_ = math.cos(th), math.sin(th)
            trig[b, i, 0], trig[b, i, 1], trig[b, i, 2], trig[b, i, 3] = c, s_, v * c, v * s_
            i += 1
            if i == n:
                i = 0
                b += 1

    @njit(cache=True)
    def threads_for(points, n_threads):
        return n_threads if points >= PARALLEL_FROM and n_threads > 1 else 1

    @njit(cache=True)
    def _push_range(X, pred, ref, d_all, jx, dbuf, nbuf, slot, noise, use_noise, j, lo, hi):
        """Store the true error (and the noise held now) of points [lo, hi) as delay-line sample ``slot``."""
        n = X.shape[1]
        row = jx if d_all.shape[0] > 1 else 0
        b = lo // n  # (b, i) of point q = b·n + i, stepped without a division per point
        i = lo - b * n
        for _ in range(lo, hi):
            x, y, th, v = X[b, i, 0], X[b, i, 1], X[b, i, 2], X[b, i, 3]
            vx, vy = v * math.cos(th), v * math.sin(th)
            p = pred[i]
            if p < 0:
                dbuf[slot, b, i, 0] = x - ref[jx, 0]
                dbuf[slot, b, i, 1] = y - ref[jx, 1]
                dbuf[slot, b, i, 2] = vx - ref[jx, 2]
                dbuf[slot, b, i, 3] = vy - ref[jx, 3]
            else:
                thp, vp = X[b, p, 2], X[b, p, 3]
                dbuf[slot, b, i, 0] = (x - X[b, p, 0]) - d_all[row, i, 0]
                dbuf[slot, b, i, 1] = (y - X[b, p, 1]) - d_all[row, i, 1]
                dbuf[slot, b, i, 2] = vx - vp * math.cos(thp)
                dbuf[slot, b, i, 3] = vy - vp * math.sin(thp)
            if use_noise:
                for c in range(4):
                    nbuf[slot, b, i, c] = noise[j, b, i, c]
            i += 1
            if i == n:
                i = 0
                b += 1

    @njit(cache=True)
    def _rk4_chunk(lo, hi, X, Xn, k1, k2, k3, k4, S1, S2, S3, S4, T1, T2, T3, T4, r1, rs, t, j, pred, ref, d_all,
                   K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask,
                   taus, dbuf, dc, dsize, dinit, nbuf, dt):
        """A whole RK4 step for points [lo, hi), X → Xn.  A point needs its predecessor (the
        previous point) at the same stage, so stage s is also evaluated on a halo of 4 − s
        points below lo: identical values to those the neighbouring chunk computes (each stage
        has its own buffers), so chunks run a whole step without synchronising."""
        if use_delay:  # this step's delay-line sample, for the chunk and its halo (identical writes)
            _push_range(X, pred, ref, d_all, 2 * j, dbuf, nbuf, (dc - 1) % dsize, noise, use_noise, j,
                        max(lo - 3, 0), hi)
        d1 = 2 * j if d_all.shape[0] > 1 else 0
        d2 = 2 * j + 1 if d_all.shape[0] > 1 else 0
        d3 = 2 * j + 2 if d_all.shape[0] > 1 else 0
        _trig_range(X, 0.0, k1, S1, T1, max(lo - 4, 0), hi)
        _stage_range(max(lo - 3, 0), hi, S1, k1, r1, t, 2 * j, pred, ref, d_all, K, BtP, rho, layer, robust, u_max,
                     a_max, w_max, sat, v_min, noise, use_noise, j, use_delay, dmask, taus, dbuf, dc, dsize, dinit,
                     nbuf, dt, T1, d1, True)
        _trig_range(X, 0.5 * dt, k1, S2, T2, max(lo - 3, 0), hi)
        _stage_range(max(lo - 2, 0), hi, S2, k2, rs, t + 0.5 * dt, 2 * j + 1, pred, ref, d_all, K, BtP, rho, layer,
                     robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, j, use_delay, dmask, taus, dbuf, dc,
                     dsize, dinit, nbuf, dt, T2, d2, False)
        _trig_range(X, 0.5 * dt, k2, S3, T3, max(lo - 2, 0), hi)
        _stage_range(max(lo - 1, 0), hi, S3, k3, rs, t + 0.5 * dt, 2 * j + 1, pred, ref, d_all, K, BtP, rho, layer,
                     robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, j, use_delay, dmask, taus, dbuf, dc,
                     dsize, dinit, nbuf, dt, T3, d2, False)
        _trig_range(X, dt, k3, S4, T4, max(lo - 1, 0), hi)
        _stage_range(lo, hi, S4, k4, rs, t + dt, 2 * j + 2, pred, ref, d_all, K, BtP, rho, layer, robust, u_max,
                     a_max, w_max, sat, v_min, noise, use_noise, j, use_delay, dmask, taus, dbuf, dc, dsize, dinit,
                     nbuf, dt, T4, d3, False)
        n = X.shape[1]
        dt6 = dt / 6.0
        b = lo // n  # (b, i) of point q = b·n + i, stepped without a division per point
        i = lo - b * n
        for _ in range(lo, hi):
            for c in range(4):
                Xn[b, i, c] = X[b, i, c] + dt6 * (k1[b, i, c] + 2.0 * (k2[b, i, c] + k3[b, i, c]) + k4[b, i, c])
            i += 1
            if i == n:
                i = 0
                b += 1

    @njit(cache=True, parallel=True)
    def _rk4_step(X, Xn, k1, k2, k3, k4, S1, S2, S3, S4, T1, T2, T3, T4, r1, rs, t, j, pred, ref, d_all, K, BtP,
                  rho, layer, robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf,
                  dc, dsize, dinit, nbuf, dt, par):
        total = X.shape[0] * X.shape[1]
        if par > 1:
            for c in prange(par):
                _rk4_chunk(total * c // par, total * (c + 1) // par, X, Xn, k1, k2, k3, k4, S1, S2, S3, S4, T1, T2,
                           T3, T4, r1, rs, t, j, pred, ref, d_all, K, BtP, rho, layer, robust, u_max, a_max, w_max,
                           sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc, dsize, dinit, nbuf, dt)
        else:
            _rk4_chunk(0, total, X, Xn, k1, k2, k3, k4, S1, S2, S3, S4, T1, T2, T3, T4, r1, rs, t, j, pred, ref,
                       d_all, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min, noise, use_noise,
                       use_delay, dmask, taus, dbuf, dc, dsize, dinit, nbuf, dt)

    @njit(cache=True)
    def run_block(X, k0, m, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                  noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf,
                  record_every, rec_state, rec_out, counts, variation, prev_u, has_prev, track_var, bound, status,
                  n_threads):
        """Advance X by m RK4 steps (steps k0 … k0+m−1); see the module docstring."""
        B, n = X.shape[0], X.shape[1]
        k1 = np.empty_like(X)
        k2 = np.empty_like(X)
        k3 = np.empty_like(X)
        k4 = np.empty_like(X)
        S1, S2, S3, S4 = np.empty_like(X), np.empty_like(X), np.empty_like(X), np.empty_like(X)
        T1, T2, T3, T4 = np.empty_like(X), np.empty_like(X), np.empty_like(X), np.empty_like(X)
        Xa = X.copy()  # double buffer: chunks read the old state while owners write the new one
        Xb = np.empty_like(X)
        r1 = np.empty((B, n, 17))
        rs = np.empty((B, n, 17))
        par = threads_for(B * n, n_threads)
        for j in range(m):
            k = k0 + j
            t = k * dt
            if use_delay:
                dcount_arr[0] += 1  # sample k is written by the chunks themselves (_push_range)
            dc = dcount_arr[0]
            _rk4_step(Xa, Xb, k1, k2, k3, k4, S1, S2, S3, S4, T1, T2, T3, T4, r1, rs, t, j, pred, ref, d_all, K, BtP,
                      rho, layer, robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus,
                      dbuf, dc, dsize, dinit, nbuf, dt, par)
            # stage-1 bookkeeping: delay reads out of range, counts, variation, recording
            for b in range(B):
                for i in range(n):
                    flags = int(r1[b, i, 16])
                    if flags & 16:
                        status[0] = DELAY_TOO_FAR
                        status[1] = k
                        X[:] = Xa
                        return
                    for f in range(4):
                        if flags & (1 << f):
                            counts[f, b, i] += 1
                    if track_var:
                        if has_prev[0]:
                            du0 = r1[b, i, 8] - prev_u[b, i, 0]
                            du1 = r1[b, i, 9] - prev_u[b, i, 1]
                            variation[b, i] += math.sqrt(du0 * du0 + du1 * du1)
                        prev_u[b, i, 0] = r1[b, i, 8]
                        prev_u[b, i, 1] = r1[b, i, 9]
            if track_var:
                has_prev[0] = True
            if k % record_every == 0:
                idx = k // record_every
                bad = False
                for b in range(B):
                    for i in range(n):
                        for c in range(4):
                            rec_state[idx, b, i, c] = Xa[b, i, c]
                            if not (abs(Xa[b, i, c]) <= bound):
                                bad = True
                        for c in range(12):
                            rec_out[idx, b, i, c] = r1[b, i, 4 + c]
                            if not (abs(r1[b, i, 4 + c]) <= bound):
                                bad = True
                if bad:
                    status[0] = DIVERGED
                    status[1] = k
                    X[:] = Xa
                    return
            Xa, Xb = Xb, Xa
        X[:] = Xa

    @njit(cache=True)
    def final_outputs(X, dt, k, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                      noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf, rec):
        """Outputs at the final instant (the last record), with the delay line pushed first:
        stage 1 of the step that would follow, for every point."""
        total = X.shape[0] * X.shape[1]
        if use_delay:
            dcount_arr[0] += 1
            _push_range(X, pred, ref, d_all, 0, dbuf, nbuf, (dcount_arr[0] - 1) % dsize, noise, use_noise, 0, 0, total)
        Xs = np.empty_like(X)
        trig = np.empty_like(X)
        _trig_range(X, 0.0, X, Xs, trig, 0, total)
        _stage_range(0, total, Xs, np.empty_like(X), rec, k * dt, 0, pred, ref, d_all, K, BtP, rho, layer, robust,
                     u_max, a_max, w_max, sat, v_min, noise, use_noise, 0, use_delay, dmask, taus, dbuf,
                     dcount_arr[0], dsize, dinit, nbuf, dt, trig, 0, True)


def supports(loop) -> bool:
    """Whether the kernel implements this loop (the tracking and platoon loops)."""
    from .loops import PlatoonLoop, TrackingLoop

    return AVAILABLE and isinstance(loop, (TrackingLoop, PlatoonLoop))


def threads() -> int:
    return numba.get_num_threads() if AVAILABLE else 1
