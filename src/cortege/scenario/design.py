"""[design] (the single robot, Theorems 2.1–2.3) and [followers] (every follower, Theorems 3.1–3.3).

Both sections state one LMI design; the fields they share live once in
:class:`_DesignCommon`.  A follower's design is checked by building the single-robot
section it solves (:meth:`FollowersSpec.as_design`), so both report the same problems.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from ..control import AdaptiveGain
from ..control import gain_matrix as _gain_matrix
from ..control import leader_predecessor_gains
from ..spacing import SpacingPolicy
from .numbers import Finite, Integer, Number, Positive, _Model


class _DesignCommon(_Model):
    """The fields [design] and [followers] share.  Each section narrows ``theorem`` to its own
    Literal (declared here only so that it stays the first field, as the error order expects)."""

    theorem: str
    alpha: Positive
    eta: Positive | None = None
    mu1: Positive | None = None
    mu2: Positive | None = None
    gain: list[Finite] | list[list[Finite]] | None = None
    solver: Literal["CLARABEL", "SCS"] = "CLARABEL"
    margin: Annotated[Number, Field(gt=0, lt=0.1)] = 1e-6
    # Theorem 2.3 / Remark 3.3 (noisy measurements)
    b: Positive | None = None
    b_range: tuple[Positive, Positive] | None = None
    formulation: Literal["well-posed", "thesis"] = "well-posed"
    eps0: Positive = 2e-9
    weights: tuple[Finite, Finite, Finite] = (-1.0, -2.0, 1.0)


class DesignSpec(_DesignCommon):
    """Theorem 2.1 (alpha), 2.2 (alpha, eta, mu1, mu2) or 2.3 (alpha, b or b_range; needs [noise])."""

    theorem: Literal["2.1", "2.2", "2.3"]
    target: Literal["position", "velocity"] = "position"  # Theorem 2.3 or Remark 2.1

    @model_validator(mode="after")
    def _theorem_fields(self):
        extra = [n for n in ("eta", "mu1", "mu2") if getattr(self, n) is not None]
        noisy = [n for n in ("b", "b_range") if getattr(self, n) is not None]
        if self.theorem == "2.2" and len(extra) != 3:
            missing = [n for n in ("eta", "mu1", "mu2") if getattr(self, n) is None]
            raise ValueError(f"theorem 2.2 needs eta, mu1 and mu2; missing {', '.join(missing)}")
        if self.theorem in ("2.1", "2.3") and extra:
            raise ValueError(
                f"theorem {self.theorem} does not take {', '.join(extra)}; remove them or set theorem = \"2.2\""
            )
        if self.theorem != "2.3" and noisy:
            raise ValueError(f"{', '.join(noisy)} belong to theorem 2.3 (noisy measurements); remove them or set theorem = \"2.3\"")
        if self.theorem == "2.3":
            if len(noisy) == 2:
                raise ValueError("give b (one value) or b_range (a line search over b), not both")
            if self.b_range is not None and not self.b_range[0] < self.b_range[1]:
                raise ValueError(f"b_range must be [low, high] with low < high; got {list(self.b_range)}")
            w = self.weights
            if not (w[0] < 0 and w[1] < 0 and w[2] > 0):
                raise ValueError(f"weights are (Ω_β1, Ω_β2, Ω_γ1) with Ω_β1, Ω_β2 < 0 < Ω_γ1; got {list(w)}")
        if self.gain is not None:
            self.gain_matrix()  # raises on a bad shape
        return self

    @property
    def search_range(self) -> tuple[float, float] | None:
        """The b range to search, or None when one b is given (theorem 2.3 only)."""
        if self.theorem != "2.3" or self.b is not None:
            return None
        return self.b_range or (0.1, 10.0)

    def gain_matrix(self) -> np.ndarray | None:
        """The given K as a (2, 4) array (:func:`cortege.control.gain_matrix`), or None when K is to be synthesised."""
        if self.gain is None:
            return None
        return _gain_matrix(self.gain)


class SpacingSpec(_Model):
    """``[followers] spacing``: what each follower keeps to its predecessor (:mod:`cortege.spacing`)."""

    policy: Literal["constant", "headway", "cacc", "leader-predecessor"] = "constant"
    headway: Number | None = None  # h [s]: headway, cacc
    comm_delay: Number | None = None  # θ [s]: cacc
    c1: Number | None = None  # C1: leader-predecessor

    @model_validator(mode="after")
    def _policy(self):
        self.build()  # the one validation of a policy's parameters
        return self

    def build(self) -> SpacingPolicy:
        given = {k: v for k, v in (("headway", self.headway), ("comm_delay", self.comm_delay), ("c1", self.c1))
                 if v is not None}
        needs = {"headway": ("headway",), "cacc": ("headway",), "leader-predecessor": ("c1",)}.get(self.policy, ())
        missing = [n for n in needs if n not in given]
        if missing:
            raise ValueError(f"policy '{self.policy}' needs `{missing[0]}`")
        return SpacingPolicy(self.policy, **given)


class AdaptiveSpec(_Model):
    """``[followers] robust_gain = { kind = "adaptive", law = ..., ... }``: the followers' robust
    gain ρᵢ replaced by the estimate Θ̂ᵢ(t) (Section 5.2's future work; :class:`cortege.control.AdaptiveGain`):
    law "thesis" dΘ̂/dt = γₐ‖w‖ (drifts up under noise), law "sigma" dΘ̂/dt = γₐ(‖w‖ − σΘ̂)
    (bounded), ``rate`` γₐ, ``initial`` Θ̂(0), ``theta_max`` an optional projection onto [0, Θ_max]."""

    kind: Literal["adaptive"]
    law: Literal["thesis", "sigma"]
    rate: Positive = 1.0
    sigma: Positive | None = None
    initial: Annotated[Number, Field(ge=0, allow_inf_nan=False)] = 0.0
    theta_max: Positive | None = None

    @model_validator(mode="after")
    def _law(self):
        self.build()  # the one validation of the law's parameters
        return self

    def build(self) -> AdaptiveGain:
        return AdaptiveGain(self.law, rate=self.rate, sigma=self.sigma, initial=self.initial,
                            theta_max=self.theta_max)


#: Theorem of [followers] → theorem of the single-robot design each follower solves.
SINGLE_ROBOT_THEOREM = {"3.1": "2.1", "3.2": "2.2", "3.3": "2.3"}


class FollowersSpec(_DesignCommon):
    """Design of every follower: Theorem 3.1 (alpha) or 3.2 (alpha, eta, mu1, mu2)."""

    theorem: Literal["3.1", "3.2", "3.3"]
    count: Annotated[Integer, Field(ge=1, le=10**6)] | None = None
    robust_term: bool = True  # false: uⁱ = Kⁱeⁱ only, as in Chapter 4's (4.10)
    boundary_layer: Positive | None = None
    layer_gain: Positive | None = None
    rho_rule: Literal["thesis", "certified"] | None = None
    spacing: SpacingSpec = SpacingSpec()
    #: None: the fixed ρᵢ of (3.8); an AdaptiveSpec: the adaptive gain Θ̂ᵢ(t) in its place
    robust_gain: AdaptiveSpec | None = None

    @model_validator(mode="after")
    def _check(self):
        self.as_design()  # the same checks as the single-robot theorem
        if self.robust_gain is not None:
            if self.spacing.policy != "constant":
                raise ValueError(f"robust_gain (the adaptive gain of the robust term (3.8)) needs constant spacing; "
                                 f"with spacing policy '{self.spacing.policy}' remove followers.robust_gain "
                                 f"(or use spacing policy 'constant')")
            if not self.robust_term:
                raise ValueError("robust_gain is the robust term's adaptive gain and robust_term = false removes the "
                                 "term; remove followers.robust_gain or set robust_term = true")
        if self.spacing.policy == "leader-predecessor":
            if self.gain is None:
                raise ValueError("spacing policy 'leader-predecessor' needs a given gain (followers.gain = [k1, k2] "
                                 "with k2² ≥ −4·k1, an overdamped follower): a synthesised K has no such form")
            leader_predecessor_gains(_gain_matrix(self.gain), self.spacing.c1, name="followers.gain")  # the law's rule
        if self.spacing.policy != "constant" and self.robust_term:
            raise ValueError(f"the robust term (3.8) is designed for constant spacing; with spacing policy "
                             f"'{self.spacing.policy}' set robust_term = false")
        if self.boundary_layer is not None and self.layer_gain is not None:
            raise ValueError("give one of boundary_layer (ϑ) and layer_gain (ϑ = ρ/gain), not both")
        if self.rho_rule == "thesis" and self.theorem != "3.2":
            raise ValueError("rho_rule 'thesis' needs η (theorem 3.2); use rho_rule = \"certified\"")
        return self

    def as_design(self) -> DesignSpec:
        """The single-robot design section each follower solves (3.1 → 2.1, 3.2 → 2.2, Remark 3.3 → 2.3)."""
        shared = {name: getattr(self, name) for name in _DesignCommon.model_fields if name != "theorem"}
        return DesignSpec(theorem=SINGLE_ROBOT_THEOREM[self.theorem], **shared)

    @property
    def rule(self) -> str:
        return self.rho_rule or ("thesis" if self.theorem == "3.2" else "certified")

    @property
    def layer(self) -> tuple[float | None, float | None]:
        if self.boundary_layer is None and self.layer_gain is None:
            return 0.01, None
        return self.boundary_layer, self.layer_gain
