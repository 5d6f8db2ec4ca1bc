"""Platoon designs of Chapter 3: Theorems 3.1/3.2 per follower and ρ along the chain.

Theorems 3.1 and 3.2 pose, for each follower, the LMIs of Theorems 2.1 and 2.2
((3.9) = (2.8), (3.16a–c) = (2.11)–(2.13)); :func:`cortege.design.tracking` solves them.
What is new is the robust law (3.8) and its constant ρ, which Assumption 3.2 asks to
bound the *predecessor's* acceleration.  In a chain the predecessor's acceleration is
its own input, so ρ follows from the robots ahead (DESIGN.md, "ρ along a chain"):

``thesis`` rule
    ρ₂ = max‖a_r‖ + η₁ and ρᵢ₊₁ = ηᵢ + ρᵢ, i.e. Theorem 3.2 (ii) ``‖uⁱ‖ < η + ρ``
    propagated.  Needs η for every robot, and holds only while each robot's level
    V stays below 1 — checked here with the comparison bound of :mod:`cortege.analysis.comparison`.
``certified`` rule
    ρᵢ₊₁ = ‖KⁱPⁱ^{−1/2}‖ √(sup W) + ρᵢ, with W the rigorous level bound for the actual
    initial errors and offsets: never larger than the thesis rule when it applies, and
    defined for Theorem 3.1 designs too (no η).

The boundary layer ϑᵢ is either absolute (``layer``) or ``ρᵢ/layer_gain`` (the layer's
linear gain ρ/ϑ kept constant along the chain).

Offsets with ``feedforward`` (:class:`cortege.signals.formation.BodyFrameOffsets`, turning with
the reference) are followed with velocity error vᵢ − vᵢ₋₁ − ḋᵢ and d̈ᵢ added to uᵢ: each
follower has the error dynamics of constant offsets (φ = 0), and its input bound — hence the
next follower's ρ — grows by the feedforward's share, sup‖d̈ᵢ‖ (``acceleration_bound()``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..analysis.comparison import error_from_level, feedback_gain_bound, finite_or_none, lyapunov_comparison, ultimate_level
from ..checks import finite_number
from ..model import B
from .tracking import TrackingCertificate

RULES = ("thesis", "certified")


@dataclass(frozen=True)
class ChainLink:
    """What the platoon design guarantees for one robot (robot 1 is the leader)."""

    robot: int
    certificate: TrackingCertificate
    rho: float  # bound on the predecessor's acceleration used in (3.8); 0 for the leader
    layer: float  # boundary-layer width ϑ; 0 for the leader
    initial_level: float  # e(0)ᵀPe(0)
    level_sup: float  # sup_t W(t)
    feedback_bound: float  # bound on ‖Ke‖ used by the chain rule
    input_bound: float  # bound on ‖u‖ = feedback_bound + ρ (+ ‖a_r‖ for the leader)
    thesis_input_bound: float | None  # η + ρ (+ ‖a_r‖), Theorem 3.2 (ii) as printed
    certified_input_bound: float  # ‖KP^{-1/2}‖√(sup W) + ρ (+ ‖a_r‖)
    ultimate_level: float  # ρϑ/(2α)
    valid: bool  # certificate holds and the rule's hypothesis holds (sup W < 1 for 'thesis')
    feedforward: float | None = None  # sup‖d̈ᵢ‖ of the offsets' feedforward, in every input bound; None without one

    def to_dict(self) -> dict:
        """JSON-ready; a bound that does not exist (an uncertified robot's) is None."""
        e_ult, ep_ult = error_from_level(np.array(self.ultimate_level), self.certificate.P)
        f = finite_or_none
        extra = {} if self.feedforward is None else {"offset_feedforward_bound": self.feedforward}
        return {
            "robot": self.robot,
            "theorem": self.certificate.theorem,
            "certified": self.certificate.certified,
            "rho": f(self.rho),
            "boundary_layer": self.layer,
            "initial_lyapunov_level": f(self.initial_level),
            "lyapunov_level_sup": f(self.level_sup),
            "guaranteed_max_u_norm": f(self.input_bound),
            "thesis_bound_eta_plus_rho": self.thesis_input_bound,
            "certified_bound": f(self.certified_input_bound),
            "ultimate_error_bound": f(float(e_ult)),
            "ultimate_position_error_bound": f(float(ep_ult)),
            "valid": self.valid,
            **extra,
        }


@dataclass(frozen=True)
class PlatoonDesign:
    """Leader and follower certificates with ρ, ϑ and the input bound of every robot."""

    links: tuple[ChainLink, ...]
    rule: str
    reference_acceleration: float
    level_time: np.ndarray  # grid on which the level bounds W were computed
    levels: np.ndarray  # (n, T) level bounds W_i(t), for every batch member (the largest of theirs)
    member_levels: np.ndarray | None = None  # (n, T, m) level bounds of each distinct initial state
    robust: bool = True  # the followers use the robust term of (3.8)

    @property
    def n_robots(self) -> int:
        return len(self.links)

    @property
    def K(self) -> np.ndarray:
        return np.stack([lk.certificate.K for lk in self.links])

    @property
    def BtP(self) -> np.ndarray:
        out = np.stack([B.T @ lk.certificate.P for lk in self.links])
        out[0] = 0.0
        return out

    @property
    def rho(self) -> np.ndarray:
        return np.array([lk.rho for lk in self.links])

    @property
    def layer(self) -> np.ndarray:
        arr = np.array([lk.layer for lk in self.links])
        return np.where(arr > 0, arr, 1.0)  # a zero width only occurs with ρ = 0, where it is unused

    @property
    def certified(self) -> bool:
        return all(lk.valid for lk in self.links)

    def envelopes(self, per_member: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(‖e‖ bound, ‖e_p‖ bound) per robot on ``level_time``, each shape (T, n) — a bound for
        every batch member — or, with ``per_member``, (T, m, n) for each distinct initial state
        (in the order of the ``initial_errors`` given to :func:`design_platoon`)."""
        levels = self.levels[..., None] if not per_member or self.member_levels is None else self.member_levels
        pairs = [error_from_level(levels[i], lk.certificate.P) for i, lk in enumerate(self.links)]
        e, ep = np.stack([p[0] for p in pairs], -1), np.stack([p[1] for p in pairs], -1)  # (T, m, n)
        return (e, ep) if per_member else (e[:, 0], ep[:, 0])

    def to_dict(self) -> dict:
        return {
            "rho_rule": self.rule,
            "reference_acceleration_bound": self.reference_acceleration,
            "certified": self.certified,
            "robots": [lk.to_dict() for lk in self.links],
        }


def design_platoon(
    leader: TrackingCertificate,
    followers: list[TrackingCertificate],
    *,
    reference_acceleration: float,
    initial_errors: np.ndarray,
    offsets,
    time: np.ndarray,
    layer: float | None = None,
    layer_gain: float | None = None,
    rule: str = "thesis",
    noise: list | None = None,
    robust: bool = True,
) -> PlatoonDesign:
    """Chain the certificates into a platoon design.

    noise : per robot, the :class:`cortege.analysis.comparison.NoiseTerms` of its (K, P) under the
    measurement noise, or None without noise.  With noise, every level bound W includes
    the noise terms, and the feedback bound adds ``sup‖Kδ‖`` (the law applies K to e + δ).
    initial_errors : shape (n, 4) or (m, n, 4): e(0) of the leader (2.2) and of every follower
        (3.4)–(3.5), for one initial state or for each of m distinct ones (batch members).  ρ is
        chained from the worst of them (every route of the comparison bound grows with V(0)), and
        each keeps its own level bound (``member_levels``).
    robust : False when the followers apply uⁱ = Kⁱẽⁱ without the robust term
        (``robust_term = false``); the level bounds then use the only route that holds without it.
    offsets : formation offsets (``evaluate(t) -> (d, ḋ)``) of the n−1 followers.  With
        ``offsets.feedforward`` the followers feed ḋ, d̈ forward: no forcing in the level bounds,
        and ``offsets.acceleration_bound()[i]`` added to follower i's input bounds (and so to the
        next one's ρ).
    time : the grid, from 0, on which the level bounds W(t) are computed.
    Exactly one of ``layer`` (ϑ) and ``layer_gain`` (ϑᵢ = ρᵢ/gain) is given.
    """
    if rule not in RULES:
        raise ValueError(f"rho rule must be one of {RULES}; got {rule!r}.")
    if (layer is None) == (layer_gain is None):
        raise ValueError("give exactly one of `boundary_layer` and `layer_gain`.")
    for name, value in (("boundary_layer", layer), ("layer_gain", layer_gain)):
        if value is not None:
            finite_number(value, name)
    n = len(followers) + 1
    e0 = np.asarray(initial_errors, dtype=float)
    if e0.ndim == 2:
        e0 = e0[None]
    if e0.shape[1:] != (n, 4):
        raise ValueError(f"initial_errors must have shape ({n}, 4) or (members, {n}, 4); got {e0.shape}.")
    if rule == "thesis":
        missing = [i + 1 for i, c in enumerate([leader, *followers]) if c.spec.eta is None]
        if missing:
            raise ValueError(
                f"the 'thesis' rho rule needs η (Theorem 2.2/3.2) for every robot; robot {missing[0]} has none. "
                "Use rho_rule = \"certified\"."
            )
    time = np.asarray(time, dtype=float)

    def ddot_of(i):
        return lambda t: offsets.evaluate(t)[1][..., i, :]

    feedforward = bool(getattr(offsets, "feedforward", False))
    constant = feedforward or math.isinf(getattr(offsets, "rate", 0.0))  # φ = 0 in (3.7)
    ff = np.asarray(offsets.acceleration_bound(), dtype=float) if feedforward else np.zeros(n - 1)
    links, levels, member_levels = [], [], []
    certs = [leader, *followers]
    rho = 0.0
    if noise is not None and len(noise) != n:
        raise ValueError(f"noise terms must be given for all {n} robots; got {len(noise)}.")
    for i, cert in enumerate(certs):
        nz = None if noise is None else noise[i]
        extra_noise = 0.0 if nz is None else nz.input
        V0s = cert.lyapunov_level(e0[:, i]) if cert.certified else np.full(e0.shape[0], np.inf)
        V0 = float(V0s.max())
        width = 0.0 if (i == 0 or not robust) else (layer if layer is not None else rho / layer_gain)
        if cert.certified:
            # a ρ that grows along an unstable chain overflows here; the check below names the robot
            with np.errstate(over="ignore", invalid="ignore"):
                Wm = lyapunov_comparison(
                    time, V0s, cert.spec.alpha, cert.P, rho, width, None if (i == 0 or constant) else ddot_of(i - 1),
                    noise=nz, robust=robust or i == 0,
                )  # (T, m)
            W = Wm.max(axis=1)
            sup = float(W.max())
            certified_fb = feedback_gain_bound(cert.K, cert.P) * math.sqrt(sup) + extra_noise
        else:
            Wm = np.full((time.size, e0.shape[0]), np.inf)
            W = Wm[:, 0]
            sup, certified_fb = math.inf, math.inf
        # ‖a_r‖, or the robust term's ρ and the offsets' feedforward sup‖d̈ᵢ‖
        ff_i = 0.0 if i == 0 else float(ff[i - 1])
        extra = reference_acceleration if i == 0 else (rho if robust else 0.0) + ff_i
        thesis_bound = (None if cert.spec.eta is None
                        else cert.spec.eta + (reference_acceleration if i == 0 else rho + ff_i))
        if rule == "thesis":
            fb, valid = cert.spec.eta + extra_noise, cert.certified and sup < 1.0
        else:
            fb, valid = certified_fb, cert.certified
        links.append(
            ChainLink(
                robot=i + 1,
                certificate=cert,
                rho=rho,
                layer=width,
                initial_level=V0,
                level_sup=sup,
                feedback_bound=fb,
                input_bound=fb + extra,
                thesis_input_bound=thesis_bound,
                certified_input_bound=certified_fb + extra,
                ultimate_level=(ultimate_level(cert.spec.alpha, rho, width, cert.P, nz, robust=robust or i == 0)
                                if (i or nz) and cert.certified else (0.0 if cert.certified else math.inf)),
                valid=valid,
                feedforward=ff_i if feedforward and i > 0 else None,
            )
        )
        levels.append(W)
        member_levels.append(Wm)
        rho = fb + extra  # the next follower's predecessor is this robot
        if i + 1 < len(certs) and not math.isfinite(rho):
            if not cert.certified:
                hint = "certify every robot, or shorten the chain"
            else:  # certified, but ρ grew through every link until the bound overflowed
                hint = (f"the certified ρ grows link by link (ρ = {links[-1].rho:.3g} at robot {i + 1}; see "
                        "[string_stability]); shorten the chain, or use rho_rule = \"thesis\" with η")
            raise ValueError(
                f"ρ along the chain is unbounded after robot {i + 1}: its certificate gives no finite input bound "
                f"(certified: {cert.certified}, sup W = {sup:.3g}); {hint}."
            )
    levels = np.array(levels)
    member = None if e0.shape[0] == 1 else np.array(member_levels)
    return PlatoonDesign(tuple(links), rule, reference_acceleration, time, levels, member, robust)
