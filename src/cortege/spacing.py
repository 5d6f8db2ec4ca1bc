"""Spacing policies of a platoon's followers: what a follower keeps to its predecessor.

The thesis's followers keep a constant offset dⁱ(t) to the predecessor and see only its state
(Chapter 3), and such a chain is never string stable (Seiler, Pant & Hedrick, IEEE TAC 2004).
The policies beyond it, per follower and per axis of the feedback-linearised double integrator
(2.5), with K = [k₁I, k₂I], k_p = −k₁, k_d = −k₂ (derivations and transfers: docs/spacing.md):

- ``constant``: e_p = pᵢ − pᵢ₋₁ − dᵢ, e_v = vᵢ − vᵢ₋₁, uᵢ = K e — the thesis.
- ``headway``: constant time headway, e_p = pᵢ − pᵢ₋₁ − dᵢ + h vᵢ: the gap grows with the
  follower's own speed.
- ``cacc``: cooperative adaptive cruise control (Ploeg et al., IEEE T-ITS 2014): the
  predecessor's acceleration, received θ late, is fed forward through the headway filter
  h u̇ᵢ = −uᵢ + k₁e_p + k₂ė_p + uᵢ₋₁(t − θ).
- ``leader-predecessor``: constant spacing with the leader's acceleration and velocity
  broadcast, mixed in with weight C1 (Swaroop & Hedrick, IEEE TAC 1996; Rajamani, *Vehicle
  Dynamics and Control*, ch. 7): uᵢ = (1 − C1)uᵢ₋₁ + C1u¹ + k₁e_p + (k₂ + C1q)e_v − C1q(vᵢ − v¹),
  q = (ζ + √(ζ² − 1))ω_n, ω_n² = k_p, 2ζω_n = k_d (needs k_d² ≥ 4k_p).

This module holds the policy's parameters (the one validation of them); the laws are in
:mod:`cortege.control`, the string-stability certificates in :mod:`cortege.analysis.spacing`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .checks import finite_number

POLICIES = ("constant", "headway", "cacc", "leader-predecessor")


@dataclass(frozen=True)
class SpacingPolicy:
    """One spacing policy and its parameters.

    headway    : h [s] of ``headway`` and ``cacc`` (> 0 there; 0 for the others).
    comm_delay : θ [s], the link delay of ``cacc``'s communicated acceleration (≥ 0).
    c1         : C1 of ``leader-predecessor``, the weight of the leader's signals (0 < C1 < 1).
    """

    policy: str = "constant"
    headway: float = 0.0
    comm_delay: float = 0.0
    c1: float = 0.0

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"spacing `policy` must be one of {', '.join(POLICIES)}; got {self.policy!r}.")
        p = f"spacing (policy '{self.policy}') "
        uses = {"headway": self.policy in ("headway", "cacc"), "comm_delay": self.policy == "cacc",
                "c1": self.policy == "leader-predecessor"}
        for name, used in uses.items():
            value = getattr(self, name)
            if not used:
                if finite_number(value, name, minimum=None, prefix=p) != 0.0:
                    raise ValueError(f"{p}does not take `{name}`; remove it or choose a policy that uses it.")
                continue
            strict = name != "comm_delay"
            object.__setattr__(self, name, finite_number(value, name, minimum=0.0, strict=strict, prefix=p))
        if self.policy == "leader-predecessor" and not self.c1 < 1.0:
            raise ValueError(f"{p}`c1` must be below 1 (the predecessor keeps weight 1 − C1); got {self.c1!r}.")

    @property
    def needs_filter_state(self) -> bool:
        """``cacc`` integrates its commanded acceleration: two more states per follower."""
        return self.policy == "cacc"

    @property
    def uses_leader(self) -> bool:
        """``leader-predecessor`` needs the leader's acceleration and velocity broadcast."""
        return self.policy == "leader-predecessor"

    def to_dict(self) -> dict:
        out = {"policy": self.policy}
        if self.policy in ("headway", "cacc"):
            out["headway"] = self.headway
        if self.policy == "cacc":
            out["comm_delay"] = self.comm_delay
        if self.policy == "leader-predecessor":
            out["c1"] = self.c1
        return out


CONSTANT = SpacingPolicy()
