"""A fused, compiled RK4 step kernel (numba) for the tracking and platoon loops.

The numpy path of :func:`cortege.simulator.simulate` pays a fixed cost per array operation
per RK4 stage; at the thesis's sizes (1–3 robots) that overhead dominates.  This kernel
does a whole block of steps in one compiled call: RK4 over the nonlinear unicycle (2.1),
the errors (2.2)/(3.4)–(3.5), the laws (2.7)/(2.20)/(3.8)/(3.17)/(4.10), the boundary layer,
saturation, measurement noise (drawn by the same :class:`~cortege.signals.noise.NoiseStream`),
the delay line (the same ring buffer and cubic Lagrange read as
:class:`~.history.DelayLine`), switching offsets (evaluated in numpy per block, like every
exogenous signal), decimated recording, counts and the total variation of u.

Each RK4 stage is one pass over the points q = b·n + i (robot i of batch member b): the
stage state and its trig, the error, the delay-line push (stage 1) and read, the law, and
(stage 4) the RK4 update; the delay taps are computed once per batch member, since each
member has one delay.  A whole block of steps is one call of :func:`_steps` (the stages a
loop inside it).  On more than one thread (:func:`run_block_threaded`; from ``PARALLEL_FROM``
points, when :mod:`.threads` measures that threads pay) the points are split into one
contiguous chunk per thread: with at least one batch member per thread, whole members, each
thread running the whole block; otherwise one parallel region per step, each thread running
a whole RK4 step and its bookkeeping (counts, variation, recording) for its chunk — a follower
needs its predecessor at the same stage, so stage s is also evaluated on a halo of 4 − s points
below the chunk (identical values in per-stage buffers), and the state is double-buffered.

Spacing policies (:class:`cortege.spacing.SpacingPolicy`, ``sp`` below): ``headway`` adds h·v to
the position error; ``cacc`` carries the filter state uᵢ in state components 4, 5 and its broadcast
in per-stage slots P[..., 4:6] (θ = 0) or a second ring buffer read with the same taps (θ > 0); a
stage pass that would start at robot 2 starts at its leader instead, so the leader's broadcast is
in the halo.  ``leader-predecessor`` solves uᵢ = (1 − C1)uᵢ₋₁ + … point by point in robot order
within a batch member, so its chunks are whole batch members (one thread per member at most; a
single member runs on one thread) and need no halo.  Feed-forward offsets (ḋ, d̈ and their sums
along the chain) arrive as one exogenous array per block, like d.  What a loop does not use is
passed as None (``sp`` for the thesis's loop, ``ff`` without feed-forward, ``link`` without a link
delay): numba compiles each combination on its own with those branches folded away, so the
thesis's loop runs today's code, bit for bit and as fast (runtime flags there cost 2× in the
serial path).

An adaptive robust gain (:class:`cortege.control.AdaptiveGain`, ``ad`` below, None without one)
carries Θ̂ᵢ in state component 4 (S = 5): a follower's robust term uses its stage value in place of
ρᵢ, and dΘ̂ᵢ/dt (:func:`cortege.control.adaptive_rate` of ‖wᵢ‖, the norm the robust term computes
anyway) is its fifth derivative, 0 for the leader; Θ̂ and ‖w‖ are recorded in two more slots
(``theta_hat``, ``w_norm``).  Θ̂ᵢ is the robot's own, so it needs no halo beyond the existing one.

The reference rows are (T, 1, 6), one reference for every robot, or (T, n, 6), a team of trackers
with one each.  A centralised safety filter (``sf``, :mod:`.filtered`) splits each stage into the
laws' pass, the compiled check of the barrier conditions (:mod:`cortege.safety.compiled`) and the
robots' pass; a call the check cannot keep at û returns NEED_FILTER, Python answers it with
``SafetyFilter.apply``, and the next call resumes at that stage.  On threads
(:func:`run_block_filtered_threaded`) each stage is two parallel regions: the laws' pass of each chunk
with that chunk's share of the check (:func:`cortege.safety.compiled.check_chunk`), combined between the
regions, then the robots' pass — bit for bit the one-thread run.

It performs the numpy path's floating-point operations in the same order, so the two agree
to round-off (tests/simulator/test_kernel.py asserts 1e-12 relative on every shipped
scenario); the numpy path stays the reference.  numba is an optional extra
(``pip install cortege[fast]``); compiled code is cached on disk (``cache=True``), so only
the first run on a machine pays for compilation.  docs/performance.md has the measurements.
"""

from __future__ import annotations

import math

import numpy as np

try:  # optional extra
    import numba
    from numba import njit, prange

    from ..safety.compiled import check as filter_check
    from ..safety.compiled import PART_SLOTS, check_chunk, check_combine
    from .fpenv import flush_subnormals, restore

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only without numba
    AVAILABLE = False

#: sha-256 (first 16 hex digits) of cortege/safety/compiled.py, whose check the kernel's functions call.
#: numba's on-disk cache of this file's functions is keyed on this file alone and keeps the machine code
#: of the check it was compiled with: an edit of compiled.py must change this file too, or a checkout
#: that pulls only compiled.py runs the old check (tests/simulator/test_kernel_filter.py asserts it)
COMPILED_DIGEST = "f196622fe14be65d"
#: likewise of cortege/simulator/fpenv.py, whose MXCSR intrinsics are inlined into the kernel's functions
FPENV_DIGEST = "e5ec80971c4f6347"

# status codes returned by the kernel
OK, DIVERGED, DELAY_TOO_FAR = 0, 1, 2
#: a safety filter's call the kernel hands to SafetyFilter.apply (:mod:`cortege.safety.compiled`)
NEED_FILTER = 3
#: the slots of the per-point values the filtered path keeps between its two passes (``_keep``)
KEPT = 20
#: spacing policies as the kernel numbers them (``sp[0]``)
POLICY_CODES = {"constant": 0, "headway": 1, "cacc": 2, "leader-predecessor": 3}
HEADWAY, CACC, LEADER_PREDECESSOR = 1, 2, 3
#: batch × robots from which a stage is spread over threads (below, thread start-up costs more)
PARALLEL_FROM = 256

if AVAILABLE:
    #: constants as the callers of :func:`_steps` pass them: typed int64/bool, not Literal[int](0) —
    #: numba compiles a function once per argument type, and a literal is a type of its own (each call
    #: site with different literals was another 5-s compilation of the whole step)
    I0, I1, I4 = np.int64(0), np.int64(1), np.int64(4)
    YES, NO = np.bool_(True), np.bool_(False)

    @njit(cache=True, inline="always", error_model="numpy")
    def _taps(count, size, dt, s):
        """DelayLine.read's interpolation at time s, shared by every component and robot of a
        batch member (one delay each): (mode, ring slots of the four taps, their weights);
        mode 0 = before t = 0 (the initial value), 1 = read, 2 = further back than the line holds.  A read is then
        ((0 + w0·y0) + w1·y1) + w2·y2 + w3·y3 — the numpy path's operations (zero weights for the
        linear and one-sample reads of the first steps)."""
        x = s / dt
        if x <= 0.0:
            return 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0
        if count < 4:
            if count == 1:
                return 1, 0, 0, 0, 0, 1.0, 0.0, 0.0, 0.0
            j = min(max(math.floor(x), 0), max(count - 2, 0))
            w = x - j
            jj = int(j)
            return 1, jj % size, (jj + 1) % size, 0, 0, 1 - w, w, 0.0, 0.0
        fl = math.floor(x)
        if fl - 2 < count - size:
            return 2, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0
        start = min(max(int(fl) - 1, 0), count - 4)
        u = x - start
        return (1, start % size, (start + 1) % size, (start + 2) % size, (start + 3) % size,
                -(u - 1) * (u - 2) * (u - 3) / 6.0, u * (u - 2) * (u - 3) / 2.0, -u * (u - 1) * (u - 3) / 2.0,
                u * (u - 1) * (u - 2) / 6.0)

    @njit(cache=True, inline="always", error_model="numpy")
    def _held_slot(count, size, dt, s):
        """The ring slot of the noise sample held at time s (sample-and-hold), or −1 if gone."""
        j = min(max(math.floor(s / dt + 1e-9), 0), count - 1)
        if j < count - size:
            return -1
        return int(j) % size

    @njit(cache=True, inline="always", error_model="numpy")
    def _stage_point(X, a, KK, sk, PP, sg, b, i):
        """Stage state X + a·KK[sk] of point (b, i) (a = 0: X itself); stores (x, y, v cos θ,
        v sin θ) in PP[sg] for its successor and returns (x, y, v, cos θ, sin θ, v cos θ, v sin θ)."""
        if a == 0.0:
            x, y, th, v = X[b, i, 0], X[b, i, 1], X[b, i, 2], X[b, i, 3]
        else:
            x = X[b, i, 0] + a * KK[sk, b, i, 0]
            y = X[b, i, 1] + a * KK[sk, b, i, 1]
            th = X[b, i, 2] + a * KK[sk, b, i, 2]
            v = X[b, i, 3] + a * KK[sk, b, i, 3]
        c, s_ = math.cos(th), math.sin(th)
        vx, vy = v * c, v * s_
        PP[sg, b, i, 0], PP[sg, b, i, 1], PP[sg, b, i, 2], PP[sg, b, i, 3] = x, y, vx, vy
        return x, y, v, c, s_, vx, vy

    @njit(cache=True, inline="always", error_model="numpy")
    def _filter_point(X, a, KK, sk, b, i):
        """CACC: the stage value of follower i's filter state uᵢ (state components 4, 5)."""
        if a == 0.0:
            return X[b, i, 4], X[b, i, 5]
        return X[b, i, 4] + a * KK[sk, b, i, 4], X[b, i, 5] + a * KK[sk, b, i, 5]

    @njit(cache=True, inline="always", error_model="numpy")
    def _keep(UN, SC, b, i, u0, u1, c, s_, v, du0, du1, dth, e0, e1, e2, e3, fb0, fb1, r0, r1, outside, bad, th, nw,
              full, cacc, ad):
        """The filtered path's first pass at point (b, i): the law's u (UN, the filter's û) and what the
        robots' pass reads back (SC; v cos θ, v sin θ it reads from PP): c, s, v; dθ̂ or the CACC
        filter's rate where the loop has them; stage 1's outputs and flags only at stage 1."""
        UN[b, i, 0], UN[b, i, 1] = u0, u1
        SC[b, i, 0], SC[b, i, 1], SC[b, i, 2] = c, s_, v
        if cacc:
            SC[b, i, 5], SC[b, i, 6] = du0, du1
        if ad is not None:
            SC[b, i, 7] = dth
        if full:
            SC[b, i, 8], SC[b, i, 9], SC[b, i, 10], SC[b, i, 11] = e0, e1, e2, e3
            SC[b, i, 12], SC[b, i, 13], SC[b, i, 14], SC[b, i, 15] = fb0, fb1, r0, r1
            SC[b, i, 16], SC[b, i, 17] = (1.0 if outside else 0.0), (1.0 if bad else 0.0)
            SC[b, i, 18], SC[b, i, 19] = th, nw

    @njit(cache=True, error_model="numpy")
    def _filter_check(sf, P):
        """:func:`cortege.safety.compiled.check` of this stage (P: PP[sg]), its record in the next slot."""
        res = sf[5]
        ok = filter_check(P, sf[0], sf[10], sf[6], sf[7], sf[8], sf[21], sf[22], sf[9], sf[11], sf[12], sf[13],
                          sf[14], sf[15], sf[16], sf[17], res[2])
        if ok:
            res[2] += 1
        return ok

    @njit(cache=True, error_model="numpy")
    def _steps(lo, hi, k0, j0, m, nst, Xa, Xb, KK, PP, rr, pred, ref, d_all, K, BtP, rho, layer, robust, u_max,
               a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0, dsize, dinit, nbuf, dt,
               book, do_book, track_var, has_prev, record_every, bound, sp, ff, link, lc0, halo, ad, sf=None, part=0,
               only=0):
        """Steps k0 + j0 … k0 + j0 + m − 1 of points q = b·n + i in [lo, hi) (block rows j0 … j0 + m − 1 of the
        exogenous arrays), from state Xa, Xb the other buffer; returns (status, block row reached) — on a
        status other than OK, the state at the start of that step is in Xa if (row − j0) is even, else Xb,
        and on OK the final state is in Xa if m is even, else Xb.  ``nst`` = 1 evaluates stage 1 only
        (the final outputs: no update, no bookkeeping).

        Each RK4 stage sg (coefficient ak = 0, dt/2, dt/2, dt on KK[sg − 1]) is one pass over the points
        in order (a predecessor is the previous point, so its stage state in PP[sg] is ready): the stage
        state X + ak·KK[sg − 1], the errors (2.2)/(3.4)–(3.5), the law, dX into KK[sg].  Stage 1 also fills
        rr (17 slots per point: dX, e, u, u_fb, u_rob, a, ω, then packed flags: u_max, a_max, omega_max
        clipped, outside the layer, delay read out of range) and, with a delay, first stores the true
        error and the noise held now as the line's newest sample; stage 4 writes the RK4 update
        Xn = X + dt/6 (k1 + 2(k2 + k3) + k4).  ``halo`` > 0 (the threaded step, m = 1): stage sg also
        runs on 3 − sg points below lo, which the neighbouring chunk computes identically.
        ``sp`` = (policy code, h, C1, g, x_all) — g the leader-predecessor weight of vᵢ − v¹ per
        robot, x_all the feed-forward rows [ḋ, d̈, V, F] per robot (leader row zero) — or None for
        the thesis's loop (constant spacing, no feed-forward); ``ff`` True with feed-forward
        offsets, else None; ``link`` the CACC link delay line (ring buffer, its size, θ, count
        array) or None.  The None arguments are compile-time constants (each combination is its own
        specialisation, the branches on them folded away).  ``ad`` = (1.0 for law "sigma" else 0.0,
        γₐ, σ, 1.0 with a projection else 0.0, Θ_max) with an adaptive robust gain (Θ̂ in state
        component 4; stage 1 then also fills rr slots 17, 18 with Θ̂ and ‖w‖), else None.  The whole
        block runs in this one call (no call per step or stage: each would pass ~50 arrays, whose
        reference counting cost ~2 µs per step).  ``sf`` (with ``part`` = 0: one thread, lo = 0, hi = all points): the
        safety filter's arrays (:class:`.filtered.FilteredBlocks`), or None; with it each stage is the
        laws' pass, the compiled check and the robots' pass, and a call the check cannot keep at û
        returns (NEED_FILTER, row) with sf[5] = (row, stage) — the state at that step's start in Xa if
        (row − j0) is even, else Xb — and the next call (j0 = row, UF and FB holding apply's answer)
        skips that step's earlier stages and that stage's laws' pass.  ``part`` > 0 (the threaded filtered
        block, :func:`run_block_filtered_threaded`; m = 1, halo 0) runs stage ``only`` alone, one pass of it on
        points [lo, hi): 1 the laws' pass; 2 the robots' pass from û (the check kept it), 3 from apply's
        answer (UF, FB) — and after stage 4's robots' pass the step's bookkeeping of [lo, hi)."""
        n = Xa.shape[1]
        counts, variation, prev_u, rec_state, rec_out = book[0], book[1], book[2], book[3], book[4]  # once
        if sp is None:  # the thesis's loop
            code, hw, lp_c1, g, x_all = 0, 0.0, 0.0, rho, d_all  # g, x_all never read
        else:
            code, hw, lp_c1, g, x_all = sp[0], sp[1], sp[2], sp[3], sp[4]
        if link is None:
            cbuf, csize, theta = dbuf, 1, 0.0  # never read
        else:
            cbuf, csize, theta = link[0], link[1], link[2]
        lp_a = 1.0 - lp_c1
        cacc = code == CACC
        headway = code == HEADWAY or cacc
        lp = code == LEADER_PREDECESSOR
        h = 0.5 * dt
        dt6 = dt / 6.0
        X, Xn = Xa, Xb
        # integer bookkeeping stepped along, not divided out per step and stage (a 64-bit division is
        # ~40 cycles; fourteen of them per step were most of the kernel's fixed cost per step)
        b_lo = lo // n
        i_lo = lo - b_lo * n
        slot = (dc0 + j0) % dsize  # the delay line's slot of sample k, written at stage 1 of step k
        cslot = (lc0 + j0) % csize  # likewise the link's
        next_rec = k0 + j0 + (record_every - (k0 + j0) % record_every) % record_every  # next recorded step
        rec_idx = next_rec // record_every
        if sf is not None:  # the filter's arrays out of the tuple once (not re-read from it in the point loops)
            fUN, fUF, fSC, fFB, fFM, fres = sf[0], sf[1], sf[2], sf[3], sf[4], sf[5]
        for jj in range(j0, j0 + m):
            k = k0 + jj
            tk = k * dt
            dcount = dc0 + jj + 1  # samples in the delay line once step k's is written
            ccount = lc0 + jj + 1  # likewise the link's
            idx = -1
            if do_book and k == next_rec:
                idx = rec_idx
                rec_idx += 1
                next_rec += record_every
            for sg in range(nst):
                if part > 0 and sg != only:
                    continue  # the threaded filtered block: one stage (and one pass) per call
                if sf is not None and part == 0:
                    if fres[0] == jj and sg < fres[1]:
                        continue  # a resumed step: its stages before the one Python answered are done (KK kept)
                sk = sg - 1 if sg > 0 else 0
                ak = 0.0 if sg == 0 else (h if sg < 3 else dt)
                t = tk if sg == 0 else (tk + h if sg < 3 else tk + dt)
                jx = 2 * jj + (0 if sg == 0 else (1 if sg < 3 else 2))
                d_row = jx if d_all.shape[0] > 1 else 0
                full = sg == 0
                push = full and use_delay
                combine = sg == 3
                resume = part == 3  # a safety filter's stage answered by Python: only the second pass runs
                if sf is not None and part == 0:
                    resume = fres[0] == jj and fres[1] == sg
                # the pass's first point (b, i): ``back`` halo points below lo and, for cacc, never robot 2
                # (its predecessor's broadcast is the leader's law, so the pass starts at the leader)
                back = 3 - sg if halo > 0 else 0
                ls = lo - back
                if ls <= 0:
                    ls, b, i = 0, 0, 0
                else:
                    b, i = b_lo, i_lo - back
                    while i < 0:
                        i += n
                        b -= 1
                if cacc and i == 1:
                    ls, i = ls - 1, 0
                if sp is not None:
                    xr = x_all[d_row if x_all.shape[0] > 1 else 0]
                else:
                    xr = d_all[0]  # never read
                cmode, cs0, cs1, cs2, cs3, cg0, cg1, cg2, cg3 = 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0
                if link is not None:  # θ is one constant: the link's taps are the same for every point
                    cmode, cs0, cs1, cs2, cs3, cg0, cg1, cg2, cg3 = _taps(ccount, csize, dt, t - theta)
                rrow = ref[jx]  # (1, 6) one shared reference, or (n, 6) one per robot (a team)
                team = rrow.shape[0] > 1
                d = d_all[d_row]
                if i > 0 and pred[i] >= 0 and part <= 1:  # the first point's predecessor (the neighbouring range has the same values)
                    _stage_point(X, ak, KK, sk, PP, sg, b, i - 1)
                    if cacc:  # a follower (see the pass start above): its broadcast is its own filter state (+ d̈)
                        c0_, c1_ = _filter_point(X, ak, KK, sk, b, i - 1)
                        if ff is not None:
                            c0_, c1_ = c0_ + xr[i - 1, 2], c1_ + xr[i - 1, 3]
                        PP[sg, b, i - 1, 4], PP[sg, b, i - 1, 5] = c0_, c1_
                        if link is not None:
                            if full:
                                cbuf[cslot, b, i - 1, 0], cbuf[cslot, b, i - 1, 1] = c0_, c1_
                tb = -1  # the batch member whose taps (one delay per member) are held below; weights g (w is ω)
                mode, s0, s1, s2, s3, g0, g1, g2, g3, hs = 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0
                stop = hi
                if sf is not None:
                    if resume or part >= 2:
                        stop = ls
                for pss in range(1 if sf is None or part == 1 else 2):  # a filter's: the laws' pass, the filter, the robots' pass
                    if pss == 1:
                        if sf is not None and part == 0:  # the filter (one thread: lo = 0, hi = all)
                            if not resume:
                                if not _filter_check(sf, PP[sg]):
                                    fres[0], fres[1] = jj, sg
                                    return NEED_FILTER, jj
                            else:
                                fres[0] = -1
                        b, i = b_lo, i_lo
                    for _ in range(ls if pss == 0 else lo, stop if pss == 0 else hi):
                        if pss == 0:
                            x, y, v, c, s_, vx, vy = _stage_point(X, ak, KK, sk, PP, sg, b, i)
                            p = pred[i]
                            if p < 0:
                                ri = i if team else 0
                                e0, e1, e2, e3 = x - rrow[ri, 0], y - rrow[ri, 1], vx - rrow[ri, 2], vy - rrow[ri, 3]
                            else:
                                e0 = (x - PP[sg, b, p, 0]) - d[i, 0]
                                e1 = (y - PP[sg, b, p, 1]) - d[i, 1]
                                if headway:
                                    e0 = e0 + hw * vx
                                    e1 = e1 + hw * vy
                                e2 = vx - PP[sg, b, p, 2]
                                e3 = vy - PP[sg, b, p, 3]
                                if ff is not None:
                                    e2 = e2 - xr[i, 0]
                                    e3 = e3 - xr[i, 1]
                            uf0, uf1, cc0, cc1 = 0.0, 0.0, 0.0, 0.0
                            if cacc and p >= 0:  # the filter state, and the broadcast uᵢ (+ d̈ᵢ) for the successor
                                uf0, uf1 = _filter_point(X, ak, KK, sk, b, i)
                                cc0, cc1 = uf0, uf1
                                if ff is not None:
                                    cc0, cc1 = uf0 + xr[i, 2], uf1 + xr[i, 3]
                                PP[sg, b, i, 4], PP[sg, b, i, 5] = cc0, cc1
                                if link is not None:
                                    if full:
                                        cbuf[cslot, b, i, 0], cbuf[cslot, b, i, 1] = cc0, cc1
                            m0, m1, m2, m3 = e0, e1, e2, e3
                            bad = False
                            if push:
                                dbuf[slot, b, i, 0], dbuf[slot, b, i, 1], dbuf[slot, b, i, 2], dbuf[slot, b, i, 3] = e0, e1, e2, e3
                                if use_noise:
                                    for cc in range(4):
                                        nbuf[slot, b, i, cc] = noise[jj, b, i, cc]
                            if use_delay and dmask[i]:
                                if b != tb:
                                    sd = t - taus[jx, b]
                                    mode, s0, s1, s2, s3, g0, g1, g2, g3 = _taps(dcount, dsize, dt, sd)
                                    hs = _held_slot(dcount, dsize, dt, sd) if use_noise else 0
                                    tb = b
                                if mode == 0:
                                    m0, m1, m2, m3 = dinit[b, i, 0], dinit[b, i, 1], dinit[b, i, 2], dinit[b, i, 3]
                                elif mode == 1:
                                    m0 = (((0.0 + g0 * dbuf[s0, b, i, 0]) + g1 * dbuf[s1, b, i, 0]) + g2 * dbuf[s2, b, i, 0]) \
                                        + g3 * dbuf[s3, b, i, 0]
                                    m1 = (((0.0 + g0 * dbuf[s0, b, i, 1]) + g1 * dbuf[s1, b, i, 1]) + g2 * dbuf[s2, b, i, 1]) \
                                        + g3 * dbuf[s3, b, i, 1]
                                    m2 = (((0.0 + g0 * dbuf[s0, b, i, 2]) + g1 * dbuf[s1, b, i, 2]) + g2 * dbuf[s2, b, i, 2]) \
                                        + g3 * dbuf[s3, b, i, 2]
                                    m3 = (((0.0 + g0 * dbuf[s0, b, i, 3]) + g1 * dbuf[s1, b, i, 3]) + g2 * dbuf[s2, b, i, 3]) \
                                        + g3 * dbuf[s3, b, i, 3]
                                else:
                                    m0, m1, m2, m3 = 0.0, 0.0, 0.0, 0.0
                                    bad = True
                                if use_noise:
                                    if hs < 0:
                                        bad = True
                                    else:
                                        m0, m1, m2, m3 = m0 + nbuf[hs, b, i, 0], m1 + nbuf[hs, b, i, 1], m2 + nbuf[hs, b, i, 2], \
                                            m3 + nbuf[hs, b, i, 3]
                            elif use_noise:
                                m0 = e0 + noise[jj, b, i, 0]
                                m1 = e1 + noise[jj, b, i, 1]
                                m2 = e2 + noise[jj, b, i, 2]
                                m3 = e3 + noise[jj, b, i, 3]
                            q2, q3 = m2, m3
                            if cacc and p >= 0:  # ė_p = e_v + h uᵢ (− ḋᵢ): the filter's feedback acts on [e_p; ė_p]
                                q2 = m2 + hw * uf0
                                q3 = m3 + hw * uf1
                                if ff is None:
                                    q2 = q2 - xr[i, 0]
                                    q3 = q3 - xr[i, 1]
                            fb0 = K[i, 0, 0] * m0 + K[i, 0, 1] * m1 + K[i, 0, 2] * q2 + K[i, 0, 3] * q3
                            fb1 = K[i, 1, 0] * m0 + K[i, 1, 1] * m1 + K[i, 1, 2] * q2 + K[i, 1, 3] * q3
                            if lp and p >= 0:  # + g (vᵢ − v¹ (− Vᵢ)); the member's leader is its robot 0
                                rl0 = vx - PP[sg, b, 0, 2]
                                rl1 = vy - PP[sg, b, 0, 3]
                                if ff is not None:
                                    rl0 = rl0 - xr[i, 4]
                                    rl1 = rl1 - xr[i, 5]
                                fb0 = fb0 + g[i] * rl0
                                fb1 = fb1 + g[i] * rl1
                            r0 = 0.0
                            r1 = 0.0
                            outside = False
                            th, nw, dth = 0.0, 0.0, 0.0  # adaptive: Θ̂ (stage value), ‖w‖, dΘ̂/dt
                            if ad is not None:
                                th = X[b, i, 4] if ak == 0.0 else X[b, i, 4] + ak * KK[sk, b, i, 4]
                            if robust:
                                w0 = BtP[i, 0, 0] * m0 + BtP[i, 0, 1] * m1 + BtP[i, 0, 2] * m2 + BtP[i, 0, 3] * m3
                                w1 = BtP[i, 1, 0] * m0 + BtP[i, 1, 1] * m1 + BtP[i, 1, 2] * m2 + BtP[i, 1, 3] * m3
                                nrm = math.sqrt(w0 * w0 + w1 * w1)
                                outside = nrm >= layer[i]
                                if ad is None:
                                    coef = -(rho[i] / max(nrm, layer[i]))
                                else:  # followers: ρᵢ → Θ̂ᵢ, dΘ̂ᵢ/dt = γₐ‖w‖ or γₐ(‖w‖ − σΘ̂), projected; the leader: ρ¹
                                    nw = nrm
                                    if p < 0:
                                        coef = -(rho[i] / max(nrm, layer[i]))
                                    else:
                                        coef = -(th / max(nrm, layer[i]))
                                        if ad[0] != 0.0:
                                            dth = ad[1] * (nrm - ad[2] * th)
                                        else:
                                            dth = ad[1] * nrm
                                        if ad[3] != 0.0 and th >= ad[4] and dth > 0.0:
                                            dth = 0.0
                                r0, r1 = coef * w0, coef * w1
                            u0 = fb0 + r0
                            u1 = fb1 + r1
                            du0, du1 = 0.0, 0.0
                            if p < 0:
                                ri = i if team else 0
                                u0 = u0 + rrow[ri, 4]
                                u1 = u1 + rrow[ri, 5]
                                if cacc or lp:  # the leader's broadcast command
                                    PP[sg, b, i, 4], PP[sg, b, i, 5] = u0, u1
                                    if link is not None:
                                        if full:
                                            cbuf[cslot, b, i, 0], cbuf[cslot, b, i, 1] = u0, u1
                            elif cacc:
                                u0, u1 = cc0, cc1  # the filter state (+ d̈ᵢ) is the applied acceleration
                                if link is None:
                                    rc0, rc1 = PP[sg, b, p, 4], PP[sg, b, p, 5]
                                elif cmode == 0:  # before t = 0: the first broadcast
                                    rc0, rc1 = cbuf[0, b, p, 0], cbuf[0, b, p, 1]
                                elif cmode == 1:
                                    rc0 = (((0.0 + cg0 * cbuf[cs0, b, p, 0]) + cg1 * cbuf[cs1, b, p, 0]) + cg2 * cbuf[cs2, b, p, 0]) \
                                        + cg3 * cbuf[cs3, b, p, 0]
                                    rc1 = (((0.0 + cg0 * cbuf[cs0, b, p, 1]) + cg1 * cbuf[cs1, b, p, 1]) + cg2 * cbuf[cs2, b, p, 1]) \
                                        + cg3 * cbuf[cs3, b, p, 1]
                                else:
                                    rc0, rc1 = 0.0, 0.0
                                    bad = True
                                du0 = ((-uf0 + fb0) + rc0) / hw
                                du1 = ((-uf1 + fb1) + rc1) / hw
                            elif lp:  # uᵢ = f + (1 − C1) uᵢ₋₁, f = (K_lp e + g(…) + robust) + C1 u¹ (+ F)
                                u0 = u0 + lp_c1 * PP[sg, b, 0, 4]
                                u1 = u1 + lp_c1 * PP[sg, b, 0, 5]
                                if ff is not None:
                                    u0 = u0 + xr[i, 6]
                                    u1 = u1 + xr[i, 7]
                                u0 = u0 + lp_a * PP[sg, b, p, 4]
                                u1 = u1 + lp_a * PP[sg, b, p, 5]
                                PP[sg, b, i, 4], PP[sg, b, i, 5] = u0, u1
                            elif ff is not None:
                                u0 = u0 + xr[i, 2]
                                u1 = u1 + xr[i, 3]
                            if sf is not None:  # the law's u for the safety filter, and what the robots' pass needs
                                _keep(fUN, fSC, b, i, u0, u1, c, s_, v, du0, du1, dth, e0, e1, e2, e3, fb0, fb1, r0, r1,
                                      outside, bad, th, nw, full, cacc, ad)
                                i += 1
                                if i == n:
                                    i = 0
                                    b += 1
                                continue
                        elif sf is not None:  # the robots' pass: the filter's u (û, or apply's answer)
                            n0, n1 = fUN[b, i, 0], fUN[b, i, 1]
                            u0, u1, bits = n0, n1, 0
                            if resume:
                                u0, u1, bits = fUF[b, i, 0], fUF[b, i, 1], fFB[b, i]
                            SC = fSC
                            c, s_, v = SC[b, i, 0], SC[b, i, 1], SC[b, i, 2]
                            vx, vy = PP[sg, b, i, 2], PP[sg, b, i, 3]
                            du0, du1, dth = 0.0, 0.0, 0.0
                            if cacc:
                                du0, du1 = SC[b, i, 5], SC[b, i, 6]
                            if ad is not None:
                                dth = SC[b, i, 7]
                            e0, e1, e2, e3, fb0, fb1, r0, r1, th, nw = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                            outside, bad = False, False
                            if full:
                                e0, e1, e2, e3 = SC[b, i, 8], SC[b, i, 9], SC[b, i, 10], SC[b, i, 11]
                                fb0, fb1, r0, r1 = SC[b, i, 12], SC[b, i, 13], SC[b, i, 14], SC[b, i, 15]
                                outside, bad = SC[b, i, 16] != 0.0, SC[b, i, 17] != 0.0
                                th, nw = SC[b, i, 18], SC[b, i, 19]
                            if full:  # u_nominal, u_correction; the step's filter masks, or-ed over its stages
                                base = 17 if ad is None else 19
                                rr[b, i, base], rr[b, i, base + 1] = n0, n1
                                rr[b, i, base + 2], rr[b, i, base + 3] = u0 - n0, u1 - n1
                                fFM[b, i] = bits
                            else:
                                fFM[b, i] |= bits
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
                        KK[sg, b, i, 0], KK[sg, b, i, 1], KK[sg, b, i, 2], KK[sg, b, i, 3] = vx, vy, w, a
                        if cacc:
                            KK[sg, b, i, 4], KK[sg, b, i, 5] = du0, du1
                        if ad is not None:
                            KK[sg, b, i, 4] = dth
                        if combine:
                            Xn[b, i, 0] = X[b, i, 0] + dt6 * (KK[0, b, i, 0] + 2.0 * (KK[1, b, i, 0] + KK[2, b, i, 0]) + vx)
                            Xn[b, i, 1] = X[b, i, 1] + dt6 * (KK[0, b, i, 1] + 2.0 * (KK[1, b, i, 1] + KK[2, b, i, 1]) + vy)
                            Xn[b, i, 2] = X[b, i, 2] + dt6 * (KK[0, b, i, 2] + 2.0 * (KK[1, b, i, 2] + KK[2, b, i, 2]) + w)
                            Xn[b, i, 3] = X[b, i, 3] + dt6 * (KK[0, b, i, 3] + 2.0 * (KK[1, b, i, 3] + KK[2, b, i, 3]) + a)
                            if cacc:
                                Xn[b, i, 4] = X[b, i, 4] + dt6 * (KK[0, b, i, 4] + 2.0 * (KK[1, b, i, 4] + KK[2, b, i, 4]) + du0)
                                Xn[b, i, 5] = X[b, i, 5] + dt6 * (KK[0, b, i, 5] + 2.0 * (KK[1, b, i, 5] + KK[2, b, i, 5]) + du1)
                            if ad is not None:
                                Xn[b, i, 4] = X[b, i, 4] + dt6 * (KK[0, b, i, 4] + 2.0 * (KK[1, b, i, 4] + KK[2, b, i, 4]) + dth)
                        if full:  # outputs and flags are only needed at stage 1 (recording, counts)
                            rr[b, i, 0], rr[b, i, 1], rr[b, i, 2], rr[b, i, 3] = vx, vy, w, a
                            rr[b, i, 4], rr[b, i, 5], rr[b, i, 6], rr[b, i, 7] = e0, e1, e2, e3
                            rr[b, i, 8], rr[b, i, 9], rr[b, i, 10], rr[b, i, 11] = u0, u1, fb0, fb1
                            rr[b, i, 12], rr[b, i, 13], rr[b, i, 14], rr[b, i, 15] = r0, r1, a, w
                            rr[b, i, 16] = (1.0 if cu else 0.0) + (2.0 if ca else 0.0) + (4.0 if cw else 0.0) \
                                + (8.0 if outside else 0.0) + (16.0 if bad else 0.0)
                            if ad is not None:
                                rr[b, i, 17], rr[b, i, 18] = th, nw
                        i += 1
                        if i == n:
                            i = 0
                            b += 1
            if do_book and (part == 0 or (part >= 2 and only == nst - 1)):
                status = _book_range(lo, hi, b_lo, i_lo, X, rr, counts, variation, prev_u, rec_state, rec_out, track_var,
                                     has_prev or jj > j0, idx, bound, ad, sf, k)
                if status != OK:
                    return status, jj
            X, Xn = Xn, X
            slot = slot + 1 if slot + 1 < dsize else 0
            cslot = cslot + 1 if cslot + 1 < csize else 0
        return OK, j0 + m

    @njit(cache=True, inline="always", error_model="numpy")
    def _book_range(lo, hi, b_lo, i_lo, X, r1, counts, variation, prev_u, rec_state, rec_out, track_var, has_prev,
                    idx, bound, ad, sf, k):
        """Stage-1 bookkeeping of points [lo, hi) — point lo is (b_lo, i_lo) — at a step from state X:
        clip and layer counts, the total variation of u, and (``idx`` ≥ 0) record ``idx`` of X and the outputs.  Returns
        DELAY_TOO_FAR if a delayed read fell outside the line (it outranks), DIVERGED if a recorded value is
        non-finite or beyond ``bound``, else OK; either ends the run, so the range's other points are
        still counted and recorded."""
        n = X.shape[1]
        status = OK
        b, i = b_lo, i_lo
        if sf is not None:  # out of the tuple once
            fFM, fcount, ffirst, flast = sf[4], sf[18], sf[19], sf[20]
        for _ in range(lo, hi):
            flags = int(r1[b, i, 16])
            if flags & 16:  # sticky, not a return: an exit from inside this loop cost ~70 ns per step (numba 0.68)
                status = DELAY_TOO_FAR
            for f in range(4):
                if flags & (1 << f):
                    counts[f, b, i] += 1
            if track_var:
                if has_prev:
                    du0 = r1[b, i, 8] - prev_u[b, i, 0]
                    du1 = r1[b, i, 9] - prev_u[b, i, 1]
                    variation[b, i] += math.sqrt(du0 * du0 + du1 * du1)
                prev_u[b, i, 0] = r1[b, i, 8]
                prev_u[b, i, 1] = r1[b, i, 9]
            if idx >= 0:
                for c in range(X.shape[2]):
                    rec_state[idx, b, i, c] = X[b, i, c]
                    if not (abs(X[b, i, c]) <= bound) and status == OK:
                        status = DIVERGED
                for c in range(12):
                    rec_out[idx, b, i, c] = r1[b, i, 4 + c]
                    if not (abs(r1[b, i, 4 + c]) <= bound) and status == OK:
                        status = DIVERGED
                if ad is not None:  # theta_hat, w_norm
                    for c in range(2):
                        rec_out[idx, b, i, 12 + c] = r1[b, i, 17 + c]
                        if not (abs(r1[b, i, 17 + c]) <= bound) and status == OK:
                            status = DIVERGED
                if sf is not None:  # u_nominal, u_correction
                    src, dst = (17, 12) if ad is None else (19, 14)
                    for c in range(4):
                        rec_out[idx, b, i, dst + c] = r1[b, i, src + c]
                        if not (abs(r1[b, i, src + c]) <= bound) and status == OK:
                            status = DIVERGED
            if sf is not None:  # the filter's masks of the step (any stage): counts, first and last step
                bits = fFM[b, i]
                for f in range(3):
                    if bits & (1 << f):
                        fcount[f, b, i] += 1
                        if ffirst[f, b, i] < 0:
                            ffirst[f, b, i] = k
                        flast[f, b, i] = k
            i += 1
            if i == n:
                i = 0
                b += 1
        return status

    @njit(cache=True, inline="always", error_model="numpy")
    def _step_status(statuses, par):
        """One step's status from its ``par`` chunks': a delayed read out of range outranks divergence, whichever
        chunk saw it."""
        worst = OK
        for c in range(par):
            if statuses[c] == DELAY_TOO_FAR or (statuses[c] == DIVERGED and worst == OK):
                worst = statuses[c]
        return worst

    @njit(cache=True, inline="always", error_model="numpy")
    def _chunk(c, par, B, n, whole):
        """Points [lo, hi) of chunk c of ``par`` (q = b·n + i): whole batch members when ``whole``, else an equal
        share of the B·n points (a member's chain may be cut)."""
        if whole:
            return n * (B * c // par), n * (B * (c + 1) // par)
        return B * n * c // par, B * n * (c + 1) // par

    @njit(cache=True, parallel=True, error_model="numpy")
    def _threaded(par, whole, Xa, Xb, KK, PP, r1, k0, j0, m, pred, ref, d_all, K, BtP, rho, layer, robust, u_max,
                  a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0, dsize, dinit, nbuf,
                  dt, book, track_var, has_prev, record_every, bound, sp, ff, link, lc0, ad, rows):
        """Block rows j0 … j0 + m − 1 split into ``par`` contiguous chunks of points, one per thread;
        each chunk's status into book[5], the row it stopped at into rows.  ``whole``: chunks of whole
        batch members, which do not interact, so each thread runs all m steps without waiting for
        the others (one parallel region per block, not per step: no thread waits at a per-step
        barrier for one that the machine's load has descheduled; also the leader-predecessor
        recurrence's split).  Otherwise m = 1 and chunks of points with a halo of 3 − s points
        at stage s (:func:`_steps`)."""
        B, n = Xa.shape[0], Xa.shape[1]
        halo = I0 if whole else np.int64(3)
        for c in prange(par):
            fp = flush_subnormals()  # each thread's own MXCSR
            lo, hi = _chunk(c, par, B, n, whole)
            st, row = _steps(lo, hi, k0, j0, m, I4, Xa, Xb, KK, PP, r1, pred, ref, d_all, K, BtP, rho, layer, robust,
                             u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0,
                             dsize, dinit, nbuf, dt, book, YES, track_var, has_prev, record_every, bound, sp, ff,
                             link, lc0, halo, ad)
            book[5][c] = st
            rows[c] = row
            restore(fp)

    @njit(cache=True, inline="always", error_model="numpy")
    def _copy(dst, src):
        """dst[...] = src for two (batch, robot, S) arrays, as a loop: numba's array assignment brings
        its error-message formatting, ~2 s more compilation."""
        for b in range(dst.shape[0]):
            for i in range(dst.shape[1]):
                for c in range(dst.shape[2]):
                    dst[b, i, c] = src[b, i, c]

    @njit(cache=True, inline="always", error_model="numpy")
    def _buffers(X, sp, ad):
        """A block's work arrays: the four stage derivatives KK, per stage what a successor reads PP
        (x, y, v cos θ, v sin θ, + the broadcast acceleration), the double-buffered state (chunks
        read the old state while owners write the new one) and the stage-1 outputs r1."""
        B, n = X.shape[0], X.shape[1]
        code = 0 if sp is None else sp[0]
        KK = np.empty((4, B, n, X.shape[2]))
        PP = np.empty((4, B, n, 6 if code >= CACC else X.shape[2]))
        return KK, PP, X.copy(), np.empty_like(X), np.empty((B, n, 17 if ad is None else 19))  # adaptive: + Θ̂, ‖w‖

    @njit(cache=True, inline="always", error_model="numpy")
    def _finish(worst, row, k0, m, status, use_delay, dcount_arr, dc0, link, lc0, track_var, has_prev):
        """After a block: its status (and the step it stopped at), or the delay lines' counts moved on."""
        if worst != OK:
            status[0] = worst
            status[1] = k0 + row
            return
        if use_delay:
            dcount_arr[0] = dc0 + m
        if link is not None:
            link[3][0] = lc0 + m
        if track_var and m > 0:
            has_prev[0] = True

    @njit(cache=True, error_model="numpy")
    def run_block(X, k0, m, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                  noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf,
                  record_every, rec_state, rec_out, counts, variation, prev_u, has_prev, track_var, bound, status,
                  sp, ff, link, ad):
        """Advance X by m RK4 steps (steps k0 … k0+m−1) on one thread, the whole block in one
        :func:`_steps` call; see the module docstring.  Subnormals are flushed to zero (:mod:`.fpenv`)."""
        B, n = X.shape[0], X.shape[1]
        KK, PP, Xa, Xb, r1 = _buffers(X, sp, ad)
        book = (counts, variation, prev_u, rec_state, rec_out, np.zeros(1, dtype=np.int64))
        dc0 = dcount_arr[0]
        lc0 = 0 if link is None else link[3][0]
        fp = flush_subnormals()  # after the allocations: nothing below raises
        worst, row = _steps(I0, B * n, k0, I0, m, I4, Xa, Xb, KK, PP, r1, pred, ref, d_all, K, BtP, rho, layer,
                            robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus,
                            dbuf, dc0, dsize, dinit, nbuf, dt, book, YES, track_var, has_prev[0], record_every,
                            bound, sp, ff, link, lc0, I0, ad)
        restore(fp)
        _copy(X, Xa if row % 2 == 0 else Xb)
        _finish(worst, row, k0, m, status, use_delay, dcount_arr, dc0, link, lc0, track_var, has_prev)

    @njit(cache=True, error_model="numpy")
    def run_block_threaded(X, k0, m, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat,
                           v_min, noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf,
                           record_every, rec_state, rec_out, counts, variation, prev_u, has_prev, track_var, bound,
                           status, par, sp, ff, link, ad):
        """:func:`run_block` on ``par`` ≥ 2 threads (:func:`plan_threads`): with at least one batch
        member per thread (or the leader-predecessor recurrence), one parallel region for the block,
        whole members per thread; otherwise one parallel region per step, chunks with a halo (see
        :func:`_threaded`).  A separate function so that a run on one thread never compiles the
        parallel code.  After a failure with whole members per thread, the members of the threads
        that did not fail have run on to the block's end: ``X`` and the records are not one instant's
        (the caller raises; the status and step are the earliest failure's)."""
        B, n = X.shape[0], X.shape[1]
        KK, PP, Xa, Xb, r1 = _buffers(X, sp, ad)
        book = (counts, variation, prev_u, rec_state, rec_out, np.zeros(par, dtype=np.int64))
        dc0 = dcount_arr[0]
        lc0 = 0 if link is None else link[3][0]
        worst, row = OK, m
        rows = np.zeros(par, dtype=np.int64)
        if B >= par:  # whole members per thread for the whole block
            _threaded(par, YES, Xa, Xb, KK, PP, r1, k0, I0, m, pred, ref, d_all, K, BtP, rho, layer, robust, u_max,
                      a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0, dsize, dinit,
                      nbuf, dt, book, track_var, has_prev[0], record_every, bound, sp, ff, link, lc0, ad, rows)
            for c in range(par):  # the earliest failure; a delayed read out of range outranks divergence
                st = book[5][c]
                if st != OK and (worst == OK or rows[c] < row or (rows[c] == row and st == DELAY_TOO_FAR)):
                    worst, row = st, rows[c]
            _copy(X, Xa if m % 2 == 0 else Xb)
        else:  # one chain longer than a thread's share: one parallel region per step
            for j in range(m):
                hp = has_prev[0] or j > 0
                _threaded(par, NO, Xa, Xb, KK, PP, r1, k0, j, I1, pred, ref, d_all, K, BtP, rho, layer, robust,
                          u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0, dsize,
                          dinit, nbuf, dt, book, track_var, hp, record_every, bound, sp, ff, link, lc0, ad, rows)
                worst = _step_status(book[5], par)
                if worst != OK:
                    row = j
                    break
                Xa, Xb = Xb, Xa
            _copy(X, Xa)
        _finish(worst, row, k0, m, status, use_delay, dcount_arr, dc0, link, lc0, track_var, has_prev)

    @njit(cache=True, error_model="numpy")
    def run_block_filtered(Xa, Xb, KK, PP, r1, k0, j0, m, nst, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max,
                           a_max, w_max, sat, v_min, noise, use_noise, taus, use_delay, dmask, dbuf, dc0, dsize, dinit,
                           nbuf, record_every, rec_state, rec_out, counts, variation, prev_u, has_prev, do_book,
                           track_var, bound, sp, ff, link, lc0, ad, sf):
        """Rows j0 … m − 1 of a block with a safety filter (``sf``, :mod:`cortege.simulator.filtered`),
        on one thread, from state Xa (Xb the other buffer), the work arrays the caller's (they outlive
        a call: a call stops with NEED_FILTER at a stage whose filter call Python answers, and the
        next call resumes there); ``nst`` = 1: the final outputs.  Returns :func:`_steps`'s
        (status, row)."""
        B, n = Xa.shape[0], Xa.shape[1]
        book = (counts, variation, prev_u, rec_state, rec_out, np.zeros(1, dtype=np.int64))
        fp = flush_subnormals()
        st, row = _steps(I0, B * n, k0, j0, m - j0, nst, Xa, Xb, KK, PP, r1, pred, ref, d_all, K, BtP, rho, layer,
                         robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0,
                         dsize, dinit, nbuf, dt, book, do_book, track_var, has_prev, record_every, bound, sp, ff, link,
                         lc0, I0, ad, sf)
        restore(fp)
        return st, row

    @njit(cache=True, error_model="numpy")
    def _filter_check_combined(sf, P, parts, moved, deferred, par):
        """:func:`_filter_check` from the chunks' shares (:func:`cortege.safety.compiled.check_combine`)."""
        res = sf[5]
        ok = check_combine(P, sf[0], sf[10], sf[6], sf[7], sf[8], sf[21], sf[22], sf[9], sf[11], sf[12], sf[13], sf[14],
                           sf[15], sf[16], sf[17], res[2], parts, moved, deferred, par)
        if ok:
            res[2] += 1
        return ok

    @njit(cache=True, parallel=True, error_model="numpy")
    def _filtered_parts(par, whole, part, sg, Xa, Xb, KK, PP, r1, k0, jj, nst, pred, ref, d_all, K, BtP, rho, layer,
                        robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0,
                        dsize, dinit, nbuf, dt, book, do_book, track_var, has_prev, record_every, bound, sp, ff, link,
                        lc0, ad, sf, parts, moved, deferred):
        """One pass (``part``, :func:`_steps`) of stage ``sg`` of block row ``jj`` on ``par`` threads: contiguous
        chunks of points, whole batch members when ``whole``; each chunk's status into book[5].  A chunk's
        laws' pass evaluates its first point's predecessor itself (and, for cacc, a chunk starting at
        robot 2 its leader): the same values its neighbour computes.  After its laws' pass (part 1) the
        thread does its chunk's share of the check (:func:`cortege.safety.compiled.check_chunk`) while the
        chunk's values are in its cache."""
        B, n = Xa.shape[0], Xa.shape[1]
        for c in prange(par):
            fp = flush_subnormals()  # each thread's own MXCSR
            lo, hi = _chunk(c, par, B, n, whole)
            st, row = _steps(lo, hi, k0, jj, I1, nst, Xa, Xb, KK, PP, r1, pred, ref, d_all, K, BtP, rho, layer, robust,
                             u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0,
                             dsize, dinit, nbuf, dt, book, do_book, track_var, has_prev, record_every, bound, sp, ff,
                             link, lc0, I0, ad, sf, part, sg)
            book[5][c] = st
            if part == 1:
                check_chunk(PP[sg], sf[0], sf[10], sf[6], sf[7], sf[8], sf[21], sf[9], sf[11], sf[12], sf[13], sf[14],
                            lo, hi, c, parts, moved, deferred)
            restore(fp)

    @njit(cache=True, error_model="numpy")
    def run_block_filtered_threaded(Xa, Xb, KK, PP, r1, k0, j0, m, nst, dt, ref, d_all, pred, K, BtP, rho, layer,
                                    robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, taus, use_delay, dmask,
                                    dbuf, dc0, dsize, dinit, nbuf, record_every, rec_state, rec_out, counts, variation,
                                    prev_u, has_prev, do_book, track_var, bound, sp, ff, link, lc0, ad, sf, par):
        """:func:`run_block_filtered` on ``par`` ≥ 2 threads (``nst`` = 4), the same (status, row) and the same
        results bit for bit: each stage is the laws' pass (:func:`_filtered_parts`), the check of the
        barrier conditions, each thread's share done in the same region on its own chunk
        (:func:`cortege.safety.compiled.check_chunk`) and combined after it (``check_combine``), then the
        robots' pass — two parallel regions per stage, where the unfiltered threaded step has one per
        step — and a call the check cannot
        keep returns NEED_FILTER as there.  Chunks of whole batch members when there are at least
        ``par`` members, else of points (not for leader-predecessor, whose law is a recurrence along a
        member's chain: :func:`plan_threads` gives it at most one thread per member)."""
        B, n = Xa.shape[0], Xa.shape[1]
        book = (counts, variation, prev_u, rec_state, rec_out, np.zeros(par, dtype=np.int64))
        whole = B >= par
        fres = sf[5]
        parts = np.empty((par, PART_SLOTS))  # the chunks' shares of each check
        moved = np.empty((par, B))
        deferred = np.empty(sf[7].shape[0], dtype=np.int64)
        X, Xn = Xa, Xb
        for jj in range(j0, m):
            hp = has_prev or jj > j0
            for sg in range(nst):
                if fres[0] == jj and sg < fres[1]:
                    continue  # a resumed step: its stages before the one Python answered are done (KK kept)
                if fres[0] == jj and fres[1] == sg:
                    fres[0] = -1
                    part = 3
                else:
                    _filtered_parts(par, whole, I1, sg, X, Xn, KK, PP, r1, k0, jj, nst, pred, ref, d_all, K, BtP, rho,
                                    layer, robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask,
                                    taus, dbuf, dc0, dsize, dinit, nbuf, dt, book, do_book, track_var, hp,
                                    record_every, bound, sp, ff, link, lc0, ad, sf, parts, moved, deferred)
                    fp = flush_subnormals()  # the driver's FP work: the combined check
                    ok = _filter_check_combined(sf, PP[sg], parts, moved, deferred, par)
                    restore(fp)
                    if not ok:
                        fres[0], fres[1] = jj, sg
                        return NEED_FILTER, jj
                    part = 2
                _filtered_parts(par, whole, np.int64(part), sg, X, Xn, KK, PP, r1, k0, jj, nst, pred, ref, d_all, K,
                                BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, use_delay,
                                dmask, taus, dbuf, dc0, dsize, dinit, nbuf, dt, book, do_book, track_var, hp,
                                record_every, bound, sp, ff, link, lc0, ad, sf, parts, moved, deferred)
            if do_book:
                worst = _step_status(book[5], par)
                if worst != OK:
                    return worst, jj
            X, Xn = Xn, X
        return OK, m

    @njit(cache=True, error_model="numpy")
    def final_outputs(X, dt, k, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                      noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf, rec, sp, ff,
                      link, ad):
        """Outputs at the final instant (the last record), with the delay lines pushed first:
        stage 1 of the step that would follow, for every point (the same :func:`_steps` code)."""
        B, n = X.shape[0], X.shape[1]
        code = 0 if sp is None else sp[0]
        KK = np.empty((4, B, n, X.shape[2]))
        PP = np.empty((4, B, n, 6 if code >= CACC else X.shape[2]))
        book = (np.zeros((4, 1, 1), dtype=np.int64), np.zeros((1, 1)), np.zeros((1, 1, 2)),
                np.zeros((1, 1, 1, X.shape[2])), np.zeros((1, 1, 1, 1)), np.zeros(1, dtype=np.int64))
        dc0 = dcount_arr[0]
        lc0 = 0 if link is None else link[3][0]
        fp = flush_subnormals()
        _steps(I0, B * n, k, I0, I1, I1, X, X, KK, PP, rec, pred, ref, d_all, K, BtP, rho, layer, robust, u_max,
               a_max, w_max, sat, v_min, noise, use_noise, use_delay, dmask, taus, dbuf, dc0, dsize, dinit, nbuf, dt,
               book, NO, NO, NO, I1, np.float64(1.0), sp, ff, link, lc0, I0, ad)
        restore(fp)
        if use_delay:
            dcount_arr[0] = dc0 + 1
        if link is not None:
            link[3][0] = lc0 + 1


def threads_for(points: int, n_threads: int) -> int:
    """Threads worth starting for a step of ``points`` = batch × robots (below PARALLEL_FROM, thread
    start-up costs more than it saves)."""
    return n_threads if points >= PARALLEL_FROM and n_threads > 1 else 1


def plan_threads(batch: int, robots: int, n_threads: int, policy_code: int = 0) -> int:
    """Threads for a block: :func:`threads_for`, and for the leader-predecessor recurrence at most one
    per batch member (its chunks are whole members)."""
    par = threads_for(batch * robots, n_threads)
    return min(par, batch) if policy_code == LEADER_PREDECESSOR else par


def supports(loop) -> bool:
    """Whether the kernel implements this loop: the tracking loop (one reference shared, or one per
    robot: a team) and the platoon loop with or without an adaptive robust gain, without a safety
    filter or with a centralised one (:mod:`.filtered`; the decentralised mode runs on numpy)."""
    from .loops import PlatoonLoop, TrackingLoop

    safety = getattr(loop, "safety", None)
    return (AVAILABLE and isinstance(loop, (TrackingLoop, PlatoonLoop))
            and (safety is None or getattr(safety, "mode", None) == "centralised")
            and (not getattr(loop.reference, "per_robot", False) or isinstance(loop, TrackingLoop)))


#: what a first run says while the kernel compiles (tests and bench/ look for it)
COMPILING = "compiling the simulation kernel (once; later runs load it from the cache)"


def signature(dispatcher, args) -> tuple | None:
    """The argument types numba dispatches ``dispatcher(*args)`` on (typing ~50 arguments takes
    ~50 µs: compute it once and ask :func:`is_ready` / :func:`is_loaded`); None if numba's
    internals changed."""
    try:
        return tuple(dispatcher.typeof_pyval(a) for a in args)
    except Exception:  # pragma: no cover - numba internals changed
        return None


def is_ready(dispatcher, sig) -> bool:
    """Whether calling ``dispatcher`` with argument types ``sig`` (:func:`signature`) runs compiled
    code without compiling: compiled in this process or listed in numba's on-disk cache index
    (looked up, not loaded).  Numba internals (``overloads``, the cache's ``_index_key`` and index,
    as ``Dispatcher.compile`` and ``Cache.load_overload`` use them); if they change, True (say
    nothing rather than something wrong)."""
    if sig is None:
        return True
    try:
        if sig in dispatcher.overloads:
            return True
        cache = dispatcher._cache
        key = cache._index_key(sig, dispatcher.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # pragma: no cover - numba internals changed
        return True


def is_loaded(dispatcher, sig) -> bool:
    """Whether ``dispatcher`` is compiled for argument types ``sig`` in this process already (a call
    neither compiles nor loads from the disk cache, so its time is the kernel's); False if unknown."""
    return sig is not None and sig in dispatcher.overloads


def announce_compiling() -> bool:
    """Say on stderr (and the ``cortege`` logger) that the kernel compiles now; returns True.  The one
    line the library prints itself, once per machine: a silent pause of seconds reads as a hang."""
    import logging
    import sys

    logging.getLogger("cortege").info(COMPILING)
    print(f"cortege: {COMPILING} …", file=sys.stderr, flush=True)
    return True


def set_threads(n: int) -> int:
    """Use at most ``n`` kernel threads in this process (numba's pool keeps its size; capped by it);
    returns the count now in force."""
    if not AVAILABLE:
        return 1
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
    return numba.get_num_threads()


def announce_background(state: str = "started") -> None:
    """Say on stderr (once per process; the ``cortege`` logger every time) that this run uses numpy
    while the kernel compiles in a background process (:mod:`.warmup`) — one this run ``"started"``,
    or one still ``"running"`` from an earlier run."""
    import logging
    import sys

    same = "this run uses the numpy engine (the same results, to round-off)"
    if state == "running":
        text = f"the simulation kernel is still compiling in a background process started by an earlier run; {same}"
    else:
        text = f"{COMPILING}: in a background process; {same}"
    logging.getLogger("cortege").info(text)
    if text not in _SAID:  # once per process: a command running several simulations says it once
        _SAID.add(text)
        print(f"cortege: {text}", file=sys.stderr, flush=True)


#: the background-compilation lines already printed by this process
_SAID: set[str] = set()


def threads() -> int:
    return numba.get_num_threads() if AVAILABLE else 1
