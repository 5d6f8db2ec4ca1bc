"""The top-level :class:`Scenario`: every section, the checks that span sections, and the
objects a run is built from (reference, initial states, offsets, noise stream).

Section models live in :mod:`.sections`, :mod:`.design` and :mod:`.platoon`; this module
only joins them.  Its validators check what no one section can: [delay] and [noise]
against the platoon and the design, the platoon's robot count, and the run's size.
"""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
from pydantic import Field, model_validator

from ..model import state_from_planar
from ..signals import references as refs
from ..signals.noise import NoiseStream
from .design import DesignSpec, FollowersSpec
from .numbers import MAX_RECORDED_VALUES, _Model
from .platoon import FormationSpec, ShapeSpec, StringStabilitySpec
from .sections import (
    CircleRef,
    DelaySection,
    HarmonicRef,
    NoiseSection,
    ReferenceSpec,
    RobotSpec,
    SaturationSpec,
    SimulationSpec,
    SinusoidalDelaySpec,
    WaypointsRef,
)


class Scenario(_Model):
    """A whole scenario file, validated: see :mod:`cortege.scenario` for the schema."""

    name: Annotated[str, Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.\-]+$")]
    description: str = ""
    thesis: str | None = None
    reference: ReferenceSpec
    robots: list[RobotSpec] = Field(min_length=1)
    design: DesignSpec
    simulation: SimulationSpec
    saturation: SaturationSpec = SaturationSpec()
    followers: FollowersSpec | None = None
    formation: FormationSpec | None = None
    string_stability: StringStabilitySpec | None = None
    noise: NoiseSection | None = None
    delay: DelaySection | None = None

    @model_validator(mode="after")
    def _delayed(self):
        if self.delay is None:
            return self
        if self.followers is None:
            raise ValueError("[delay] is Chapter 4's delayed platoon; it needs [followers] and [formation]")
        if self.followers.gain is None:
            raise ValueError("Theorem 4.1 certifies a given gain: set followers.gain (e.g. [-4, -3])")
        if self.delay.build().h >= self.simulation.t_final:
            raise ValueError("the delay bound h must be shorter than simulation.t_final")
        if self.followers.spacing.policy != "constant":
            raise ValueError(f"a [delay] run is Chapter 4's law (4.10) with constant spacing; spacing policy "
                             f"'{self.followers.spacing.policy}' is not certified there: remove followers.spacing "
                             "or the [delay] section")
        if getattr(self.build_offsets(), "feedforward", False):
            raise ValueError("a [delay] run needs offsets in the world's axes (Theorem 4.1's forcing bound); "
                             "remove formation.axes = \"reference\"")
        return self

    @model_validator(mode="after")
    def _noise(self):
        noisy = [f"[{sec}] theorem {spec.theorem}" for sec, spec in (("design", self.design), ("followers", self.followers))
                 if spec is not None and spec.theorem in ("2.3", "3.3")]
        if noisy and self.noise is None:
            raise ValueError(f"{noisy[0]} designs for measurement noise; add a [noise] section (kind = \"uniform\", ...)")
        if self.noise is not None:
            built = self.noise.build()
            if built.delta_p + built.delta_v == 0 and noisy:
                raise ValueError("noise: the noise is identically zero; theorem 2.3 needs a nonzero bound")
            if self.noise.hold is not None:
                k = self.noise.hold / self.simulation.dt
                if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
                    raise ValueError(f"noise.hold ({self.noise.hold:g}) must be a whole multiple of simulation.dt "
                                     f"({self.simulation.dt:g})")
        return self

    @property
    def noise_hold_steps(self) -> int:
        if self.noise is None or self.noise.hold is None:
            return 1
        return int(round(self.noise.hold / self.simulation.dt))

    def noise_stream(self):
        """The simulator's noise (:class:`cortege.signals.noise.NoiseStream`), or None without [noise].

        Seeded by ``noise.seed`` (default ``simulation.seed + 1``, so it differs from the
        initial-state spread's stream).
        """
        if self.noise is None:
            return None
        return NoiseStream(self.noise.build(), np.random.default_rng(self.noise_seed),
                           (self.simulation.batch, self.n_robots), self.noise_hold_steps)

    @property
    def noise_seed(self) -> int | None:
        """``noise.seed``, or ``simulation.seed + 1`` when the noise section gives none."""
        if self.noise is None:
            return None
        return self.noise.seed if self.noise.seed is not None else self.simulation.seed + 1

    @model_validator(mode="after")
    def _platoon(self):
        if (self.followers is None) != (self.formation is None):
            raise ValueError("a platoon needs both [followers] and [formation]; give both or neither")
        if self.string_stability is not None and self.followers is None:
            raise ValueError("[string_stability] needs a platoon ([followers] and [formation])")
        if self.followers is None:
            return self
        n_f = self.formation.n_followers(self.followers.count)
        if n_f is None:
            if len(self.robots) == 1:
                raise ValueError("followers.count is needed when the formation is a shape and only the leader is listed")
            n_f = len(self.robots) - 1
        if self.followers.count is not None and self.followers.count != n_f:
            raise ValueError(f"followers.count = {self.followers.count} but the formation has {n_f} offsets")
        if len(self.robots) not in (1, n_f + 1):
            raise ValueError(f"list only the leader, or all {n_f + 1} robots, under [[robots]]; got {len(self.robots)}")
        # raises on inconsistent rows, and on a reference the offsets cannot turn with (axes = "reference")
        self.formation.build(n_f, self.simulation.t_final, self.reference.build(), self.reference.kind)
        return self

    @property
    def kind(self) -> str:
        """The run kind (:data:`cortege.runs.KINDS`): ``"delayed"`` with a [delay] section,
        ``"platoon"`` with [followers], else ``"tracking"``."""
        if self.delay is not None:
            return "delayed"
        if self.followers is not None:
            return "platoon"
        return "tracking"

    @property
    def n_robots(self) -> int:
        if self.followers is None:
            return len(self.robots)
        n_f = self.formation.n_followers(self.followers.count)
        return (n_f if n_f is not None else len(self.robots) - 1) + 1

    def build_offsets(self):
        """The formation offsets (None without [formation]); with ``formation.axes = "reference"``
        a :class:`cortege.signals.formation.BodyFrameOffsets` turning with the built reference."""
        if self.formation is None:
            return None
        return self.formation.build(self.n_robots - 1, self.simulation.t_final, self.build_reference(),
                                    self.reference.kind)

    @model_validator(mode="after")
    def _sizes(self):
        values = self.simulation.n_records * self.simulation.batch * self.n_robots * 16
        if values > MAX_RECORDED_VALUES:
            raise ValueError(
                f"the recorded samples would need {values * 8 / 2**30:.1f} GiB; raise simulation.record_interval, "
                "or lower simulation.batch or the number of robots"
            )
        if isinstance(self.reference, WaypointsRef) and self.simulation.t_final > self.reference.times[-1]:
            raise ValueError(
                f"simulation.t_final ({self.simulation.t_final:g}) is past the last waypoint time "
                f"({self.reference.times[-1]:g}); add waypoints or shorten t_final"
            )
        return self

    # -- advisories ------------------------------------------------------------------
    def advisories(self) -> tuple[str, ...]:
        """Warnings about a valid scenario that is likely not what its author meant; empty when none apply.

        Each is one self-contained line naming the field and what to change; nothing is
        printed (the caller renders them).  Given for: an angle (robot ``theta``, shape
        ``heading``/``half_angle``, reference or delay ``phase``) with ``|value| > 2π``, which
        looks like degrees; ``design.mu2`` or ``followers.mu2`` below the reference's largest
        speed on [0, t_final] (sampled); ``saturation.u_max`` below the reference's
        acceleration bound (skipped when the reference has none).
        """
        notes = [f"{name} = {value:g} rad looks like degrees (angles are in radians: {value:g}° = "
                 f"{math.radians(value):.4g})" for name, value in self._angles() if abs(value) > 2 * math.pi]
        ref, sim = self.build_reference(), self.simulation
        start = max(0.0, self.reference.times[0]) if isinstance(self.reference, WaypointsRef) else 0.0
        t = np.linspace(start, sim.t_final, min(sim.n_steps, 10_000) + 1)
        speed = float(np.max(np.linalg.norm(ref.evaluate(t)[1], axis=-1)))
        for section, spec in (("design", self.design), ("followers", self.followers)):
            if spec is not None and spec.mu2 is not None and speed > spec.mu2 * (1 + 1e-9):  # not on round-off
                notes.append(
                    f"{section}.mu2 = {spec.mu2:g} m/s is below the reference's top speed {speed:.4g} m/s on "
                    f"[0, {sim.t_final:g}] s: a robot at rest or given a different initial speed then starts outside "
                    f"Theorem {spec.theorem}'s velocity envelope (|e_v| ≤ μ₂); raise {section}.mu2 above {speed:.4g} "
                    "or slow the reference")
        bound, u_max = ref.acceleration_bound(), self.saturation.u_max
        if u_max is not None and bound is not None and u_max < bound * (1 - 1e-9):
            notes.append(
                f"saturation.u_max = {u_max:g} m/s² is below the reference's own acceleration (up to {bound:.4g} m/s²): "
                f"the limit will be active and the certified bounds will not apply; raise u_max above {bound:.4g} "
                "or remove it")
        notes += self._headway_advisory()
        return tuple(notes)

    def _headway_advisory(self) -> list[str]:
        """A ``headway`` (policies ``headway``, ``cacc``) below the minimum of the followers' given K:
        the column will not be string stable.  The rule is the verdict's own — the policy's
        certificate (:func:`cortege.analysis.spacing.string_certificate`) — so the warning and the verdict never disagree."""
        f = self.followers
        if f is None or f.spacing.policy not in ("headway", "cacc") or f.gain is None:
            return []
        from ..analysis.spacing import string_certificate  # the certifier, not a scenario rule: loaded when asked

        policy = f.spacing.build()
        try:
            cert = string_certificate(policy, f.as_design().gain_matrix())
        except ValueError:  # a K no headway stabilises: the verdict says so
            return []
        if cert.string_stable or cert.min_headway is None:
            return []
        return [f"followers.spacing.headway = {policy.headway:g} s is below the minimum headway {cert.min_headway:.4g} s "
                f"of this gain{' and link delay' if policy.policy == 'cacc' else ''}: the column will not be string "
                f"stable; raise it to {cert.min_headway:.4g} s or more"]

    def _angles(self) -> list[tuple[str, float]]:
        """(field, value) of every angle the file sets, in radians as the schema says."""
        out = [(f"robots[{i}].theta", r.theta) for i, r in enumerate(self.robots) if r.theta is not None]
        if isinstance(self.reference, CircleRef):
            out.append(("reference.phase", self.reference.phase))
        if isinstance(self.reference, HarmonicRef):
            out += [(f"reference.phase[{i}]", p) for i, p in enumerate(self.reference.phase)]
        if isinstance(self.delay, SinusoidalDelaySpec):
            out.append(("delay.phase", self.delay.phase))
        if self.formation is not None:
            f = self.formation
            shapes = [("start", f.start), ("end", f.end), *((f"targets[{i}]", t) for i, t in enumerate(f.targets or []))]
            for where, shape in shapes:
                if isinstance(shape, ShapeSpec):
                    out += [(f"formation.{where}.{name}", getattr(shape, name)) for name in ("heading", "half_angle")]
        return out

    # -- built objects ---------------------------------------------------------------
    def build_reference(self) -> refs.Reference:
        return self.reference.build()

    def _formation_start(self, leader: np.ndarray) -> np.ndarray:
        """Followers placed at the spacing policy's equilibrium behind ``leader`` (x, y, θ, v), so
        that eⁱ(0) = 0: at dⁱ(0) from the predecessor with the leader's heading and speed; with a
        headway h (policies ``headway``, ``cacc``) the gap is dⁱ(0) − h vⁱ (the gap grows with the
        speed); with offsets in the reference's axes each follower also moves with ḋⁱ(0)."""
        offsets = self.build_offsets()
        d0, dd0 = offsets.evaluate(0.0)
        spacing = self.followers.spacing.build()
        h = spacing.headway if spacing.policy in ("headway", "cacc") else 0.0
        feedforward = getattr(offsets, "feedforward", False)
        if not feedforward and h == 0.0:  # every follower as the leader moves, at dⁱ(0) behind its predecessor
            positions = leader[:2] + np.vstack((np.zeros(2), np.cumsum(d0, axis=0)))
            return np.column_stack((positions, np.full(len(positions), leader[2]), np.full(len(positions), leader[3])))
        lead_vel = leader[3] * np.array([math.cos(leader[2]), math.sin(leader[2])])
        vel = lead_vel + np.vstack((np.zeros(2), np.cumsum(dd0 if feedforward else np.zeros_like(d0), axis=0)))
        positions = leader[:2] + np.vstack((np.zeros(2), np.cumsum(d0 - h * vel[1:], axis=0)))
        states = state_from_planar(positions, vel)
        if not feedforward:  # the leader's own heading and speed, exactly
            states[:, 2:] = leader[2:]
        states[0] = leader
        return states

    def initial_states(self) -> np.ndarray:
        """Initial states, shape (batch, robot, 4).

        Batch member 0 is the nominal state of the file; the others add Gaussian
        position noise of standard deviation ``simulation.initial_spread`` [m], drawn
        from ``numpy.random.default_rng(simulation.seed)``.
        """
        ref = self.build_reference()
        pos0, vel0, _ = ref.evaluate(0.0)
        _, _, heading, speed = state_from_planar(pos0, vel0).tolist()  # the reference's heading and speed
        nominal = np.array(
            [[r.x, r.y, heading if r.theta is None else r.theta, speed if r.v is None else r.v] for r in self.robots]
        )
        if self.followers is not None and len(self.robots) == 1:
            nominal = self._formation_start(nominal[0])
        sim = self.simulation
        x0 = np.broadcast_to(nominal, (sim.batch,) + nominal.shape).copy()
        if sim.batch > 1 and sim.initial_spread > 0:
            rng = np.random.default_rng(sim.seed)
            x0[1:, :, :2] += rng.normal(0.0, sim.initial_spread, size=x0[1:, :, :2].shape)
        return x0
