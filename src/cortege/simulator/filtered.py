"""The kernel's blocks with a centralised safety filter (:class:`cortege.safety.SafetyFilter`).

Each RK4 stage runs in two passes over the points (:func:`.kernel._steps` with ``sf``): the laws,
giving û for every robot; then the robots, from the filter's u.  Between them the kernel checks the
barrier conditions itself (:func:`cortege.safety.compiled.check`): when û keeps all of them — most
calls — u = û and the call's record (closest pair, obstacle clearance, constraints) is kept for
the filter's counters.  Any other call stops the kernel at that stage; :class:`FilteredBlocks` hands
it to :meth:`SafetyFilter.apply` itself (the reference: the working set, the bias, safe stops,
neighbour-list rebuilds, cutoff growth, errors), gives its answer back, and the kernel resumes at
the same stage.  So the filter's u is on every call either û, exactly as ``apply`` would return it,
or ``apply``'s own u; the run agrees with the numpy engine to round-off, and the filter's counters
and per-call series (``call_gaps``, ``call_clearances``) are the same calls in the same order.

On threads (:meth:`FilteredBlocks.run_block_threaded`, when the run's :class:`.threads.ThreadPlan`
measures that they pay) each chunk of robots does its share of the check in the thread that computed
its laws (:func:`cortege.safety.compiled.check_chunk`): the same run and record, bit for bit.

The kernel-checked calls' ``wall_times`` are the kernel's time per filter call while it ran
(law, check and dynamics together: an upper bound of the check's own cost).
"""

from __future__ import annotations

import time

import numpy as np

from . import kernel
from ..safety import compiled

#: the masks a filter call reports, as the kernel packs them (FilterStep's, in order; loops.FILTER_MASKS)
ACTIVE, INFEASIBLE, STOPPED = 1, 2, 4
#: the least room per batch member for the candidate pairs (twice the largest list when repacked); a
#: rebuild in the kernel that needs more hands the call to apply, and the arrays grow
MIN_CAPACITY = 64


class FilteredBlocks:
    """``run_block`` and ``final_outputs`` of :mod:`.kernel` (the same arguments) for a loop with a
    centralised safety filter; the filter's masks, their first and last steps, and the outputs
    ``u_nominal``, ``u_correction`` in ``counts``, ``first``, ``last`` and rr's slots ``base`` … ``base + 3``."""

    def __init__(self, safety, batch: int, n: int, size: int, adaptive: bool) -> None:
        self.f = safety
        self.B, self.n = batch, n
        self.base = 17 if not adaptive else 19
        self.KK = np.empty((4, batch, n, size))
        self.PP = np.empty((4, batch, n, 6))
        self.r1 = np.empty((batch, n, self.base + 4))
        self.UN = np.zeros((batch, n, 2))
        self.UF = np.zeros((batch, n, 2))
        self.SC = np.zeros((batch, n, kernel.KEPT))
        self.FB = np.zeros((batch, n), dtype=np.int64)
        self.FM = np.zeros((batch, n), dtype=np.int64)
        self.res = np.array([-1, -1, 0], dtype=np.int64)
        self.counts = np.zeros((3, batch, n), dtype=np.int64)
        self.first = np.full((3, batch, n), -1, dtype=np.int64)
        self.last = np.full((3, batch, n), -1, dtype=np.int64)
        self.obstacles = _obstacle_arrays(safety)
        self.kernel_calls = 0  # filter calls kept at û by the compiled check
        self.kernel_rebuilds = 0  # neighbour lists rebuilt in the kernel
        #: the last block's seconds in the kernel itself (not apply's: the same on any thread count), which
        #: the run's ThreadPlan times — a block where the filter acts would otherwise say nothing of threads
        self.kernel_seconds = 0.0
        self._lists_key = None  # the state of the filter's lists that the kernel's arrays hold
        self._cap = 0  # room per member in the kernel's candidate arrays

    # ------------------------------------------------------------------ the filter's state
    def _key(self) -> tuple:
        c = self.f._cache
        return id(c.lists), len(c.lists), tuple(nl.rebuilds for nl in c.lists), c.cutoff

    def _sync(self) -> tuple:
        """The filter's neighbour lists, cutoff and accelerations as the kernel reads them (``fp``; the
        candidates as global indices, member b's in ci, cj[b·cap : b·cap + seg[b]] with room to
        rebuild; each robot's position at its member's last build), repacked when apply changed them."""
        c = self.f._cache
        B, n = self.B, self.n
        # a filter keeps its lists between runs: one built for another robot count is not this run's
        lists = len(c.lists) == B and all(nl._reference is not None and nl._reference.shape == (n, 2)
                                          for nl in c.lists)
        key = self._key()
        if key != self._lists_key:
            self._lists_key = key
            sizes = [len(nl._i) for nl in c.lists] if lists else [0]
            cap = max(MIN_CAPACITY, 2 * max(sizes), self._cap)
            self._cap = cap
            ci = np.zeros(B * cap, dtype=np.int64)
            cj = np.zeros(B * cap, dtype=np.int64)
            seg = np.zeros(B, dtype=np.int64)
            ref = np.full((B * n, 2), np.inf)
            if lists:
                for k, nl in enumerate(c.lists):
                    m = len(nl._i)
                    ci[k * cap:k * cap + m] = nl._i + k * n
                    cj[k * cap:k * cap + m] = nl._j + k * n
                    seg[k] = m
                    ref[k * n:(k + 1) * n] = nl._reference
            self._lists = (ci, cj, seg, np.zeros(B, dtype=np.int64), ref)
        tiled = c.tiled is not None and c.tiled.shape == (B * n,) and c.tiled_n == n
        acc = c.tiled if tiled else np.ones(B * n)
        fp = compiled.parameters(self.f, self.f.effective_cutoff, acc, lists and tiled)
        return fp, acc

    def _write_back(self) -> None:
        """The lists the kernel rebuilt into the filter's NeighbourList objects (and its rebuild count)."""
        ci, cj, seg, rebuilt, ref = self._lists
        if not rebuilt.any():
            return
        c = self.f._cache
        n, cap = self.n, self._cap
        for k in np.flatnonzero(rebuilt):
            nl = c.lists[k]
            m = int(seg[k])
            nl._i = (ci[k * cap:k * cap + m] - k * n).astype(np.intp)
            nl._j = (cj[k * cap:k * cap + m] - k * n).astype(np.intp)
            nl._reference = ref[k * n:(k + 1) * n].copy()
            nl.rebuilds += int(rebuilt[k])
            c.add("rebuilds", int(rebuilt[k]))
            self.kernel_rebuilds += int(rebuilt[k])
        rebuilt[:] = 0
        self._lists_key = self._key()  # the kernel's arrays are these lists

    def _sf(self, calls: int) -> tuple:
        fp, acc = self._sync()
        centers, radii, points, normals = self.obstacles
        ci, cj, seg, rebuilt, ref = self._lists
        self.gap = np.empty(calls)
        self.clear = np.empty(calls)
        self.count = np.zeros(calls, dtype=np.int64)
        return (self.UN, self.UF, self.SC, self.FB, self.FM, self.res, fp, ci, cj, ref,
                np.ascontiguousarray(acc, dtype=float), centers, radii, points, normals, self.gap, self.clear,
                self.count, self.counts, self.first, self.last, seg, rebuilt)

    def _flush(self, seconds: float, stopped: bool) -> None:
        """Fold the kernel-checked calls since the last flush into the filter's counters, in order, and
        the lists the kernel rebuilt into its neighbour lists."""
        self._write_back()
        k = int(self.res[2])
        self.res[2] = 0
        calls = k + (1 if stopped else 0)  # the stage it stopped at ran its law pass too
        if calls == 0:
            return
        c = self.f._cache
        share = seconds / calls
        gaps, clears = self.gap[:k], self.clear[:k]
        c.call_gaps.extend(gaps.tolist())
        c.call_clearances.extend(clears.tolist())
        if k:
            c.min_pair_gap = min(c.min_pair_gap, float(gaps.min()))
            c.min_clearance = min(c.min_clearance, float(clears.min()))
        c.add("constraints", int(self.count[:k].sum()))
        c.add("calls", k)
        c.wall_times.extend([share] * k)
        self.kernel_calls += k

    def _apply(self, X: np.ndarray, sg: int, dt: float) -> None:
        """SafetyFilter.apply on stage sg's state (the state X at the step's start + a·k_{sg−1}),
        its answer into UF and FB."""
        if sg == 0:
            Xs = X
        else:
            Xs = X + (0.5 * dt if sg < 3 else dt) * self.KK[sg - 1]
        u, step = self.f.apply(Xs, self.UN)
        self.UF[:] = u
        self.FB[:] = (step.active * ACTIVE) | (step.infeasible * INFEASIBLE) | (step.stopped * STOPPED)

    # ------------------------------------------------------------------ kernel.run_block's interface
    def _args(self, cur, other, j0, X, k0, m, nst, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max,
              w_max, sat, v_min, noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf,
              record_every, rec_state, rec_out, counts, variation, prev_u, has_prev, do_book, track_var, bound, sp,
              ff, link, ad, sf, par=1) -> tuple:
        """:func:`.kernel.run_block_filtered`'s arguments (rows j0 … m − 1 from state ``cur``), with ``par`` > 1
        :func:`.kernel.run_block_filtered_threaded`'s."""
        lc0 = 0 if link is None else int(link[3][0])
        return (cur, other, self.KK, self.PP, self.r1, k0, np.int64(j0), m, np.int64(nst), dt, ref, d_all, pred, K,
                BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min, noise, use_noise, taus, use_delay, dmask,
                dbuf, int(dcount_arr[0]), dsize, dinit, nbuf, record_every, rec_state, rec_out, counts, variation,
                prev_u, np.bool_(bool(has_prev[0]) or j0 > 0), do_book, track_var, bound, sp, ff, link, lc0, ad,
                sf) + ((np.int64(par),) if par > 1 else ())

    @staticmethod
    def _kernel(par: int):
        """The kernel function a block on ``par`` threads calls."""
        return kernel.run_block_filtered_threaded if par > 1 else kernel.run_block_filtered

    def compiled_as(self, args: tuple) -> tuple:
        """(the kernel's dispatcher, its argument types) for :meth:`run_block`'s or :meth:`run_block_threaded`'s
        ``args`` (``kernel.is_ready``, ``kernel.is_loaded``)."""
        X = args[0]
        par = int(args[37]) if len(args) == 42 else 1
        tail = args[38:42] if par > 1 else args[37:41]
        call = self._args(X, X, 0, *args[0:3], 4, *args[3:34], kernel.YES, args[34], args[35], *tail, self._sf(1), par)
        fn = self._kernel(par)
        return fn, kernel.signature(fn, call)

    def _run(self, X, k0, m, nst, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
             noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf, record_every, rec_state,
             rec_out, counts, variation, prev_u, has_prev, do_book, track_var, bound, sp, ff, link, ad, par=1):
        """Rows 0 … m − 1 (``nst`` = 4; on ``par`` threads) or the final outputs (``nst`` = 1, m = 1) from X;
        returns the kernel's (status, row), X advanced (on OK) or at the failed step's start."""
        fn = self._kernel(par)
        cur, other = np.ascontiguousarray(X).copy(), np.empty_like(X)
        sf = self._sf(4 * m + 1)
        self.res[:] = (-1, -1, 0)
        self.kernel_seconds = 0.0
        j0 = 0
        while True:
            call = self._args(cur, other, j0, X, k0, m, nst, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max,
                              a_max, w_max, sat, v_min, noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr,
                              dsize, dinit, nbuf, record_every, rec_state, rec_out, counts, variation, prev_u,
                              has_prev, do_book, track_var, bound, sp, ff, link, ad, sf, par)
            t0 = time.perf_counter()
            st, row = fn(*call)
            took = time.perf_counter() - t0
            self.kernel_seconds += took
            if nst == 4 and (row - j0) % 2:  # the state at the step reached (OK: the block's end)
                cur, other = other, cur
            need = st == kernel.NEED_FILTER
            self._flush(took, need)
            if not need:
                break
            j0 = int(row)
            self._apply(cur, int(self.res[1]), dt)
            sf = self._sf(4 * (m - j0) + 1)
        X[...] = cur
        return st, row

    def run_block(self, X, k0, m, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                  noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf, record_every,
                  rec_state, rec_out, counts, variation, prev_u, has_prev, track_var, bound, status, sp, ff, link, ad,
                  par=1):
        """:func:`.kernel.run_block` with the filter (on ``par`` threads: :meth:`run_block_threaded`)."""
        st, row = self._run(X, k0, m, 4, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat,
                            v_min, noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf,
                            record_every, rec_state, rec_out, counts, variation, prev_u, has_prev, kernel.YES,
                            track_var, bound, sp, ff, link, ad, par)
        if st != kernel.OK:
            status[0], status[1] = st, k0 + row
            return
        if use_delay:
            dcount_arr[0] += m
        if link is not None:
            link[3][0] += m
        if track_var and m > 0:
            has_prev[0] = True

    def run_block_threaded(self, X, k0, m, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat,
                           v_min, noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf,
                           record_every, rec_state, rec_out, counts, variation, prev_u, has_prev, track_var, bound,
                           status, par, sp, ff, link, ad):
        """:func:`.kernel.run_block_threaded` with the filter: the same results as :meth:`run_block`, bit for bit."""
        self.run_block(X, k0, m, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                       noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf, record_every,
                       rec_state, rec_out, counts, variation, prev_u, has_prev, track_var, bound, status, sp, ff, link,
                       ad, int(par))

    def final_outputs(self, X, dt, k, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                      noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf, rec, sp, ff,
                      link, ad):
        """:func:`.kernel.final_outputs` with the filter (the filter's call at the final state included);
        rec gets rr's slots, the filter's outputs in ``base`` … ``base + 3``."""
        S = X.shape[2]
        book = dict(rec_state=np.zeros((1, 1, 1, S)), rec_out=np.zeros((1, 1, 1, 1)),
                    counts=np.zeros((4, 1, 1), dtype=np.int64), variation=np.zeros((1, 1)),
                    prev_u=np.zeros((1, 1, 2)))
        self._run(X, k, 1, 1, dt, ref, d_all, pred, K, BtP, rho, layer, robust, u_max, a_max, w_max, sat, v_min,
                  noise, use_noise, taus, use_delay, dmask, dbuf, dcount_arr, dsize, dinit, nbuf, 1, book["rec_state"],
                  book["rec_out"], book["counts"], book["variation"], book["prev_u"], np.zeros(1, dtype=np.bool_),
                  kernel.NO, kernel.NO, 1.0, sp, ff, link, ad)
        rec[...] = self.r1[..., : rec.shape[-1]]
        if use_delay:
            dcount_arr[0] += 1
        if link is not None:
            link[3][0] += 1


def _obstacle_arrays(safety) -> tuple:
    """The filter's circles and walls as the kernel reads them (:func:`cortege.safety.obstacles.pack`)."""
    from ..safety.obstacles import pack

    a = pack(safety.obstacles)
    return (np.ascontiguousarray(a.centers, dtype=float).reshape(-1, 2), np.ascontiguousarray(a.radii, dtype=float),
            np.ascontiguousarray(a.points, dtype=float).reshape(-1, 2),
            np.ascontiguousarray(a.normals, dtype=float).reshape(-1, 2))
