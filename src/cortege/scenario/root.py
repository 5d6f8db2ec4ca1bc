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
from .safety import ObstacleSpec, SafetySpec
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
    reference: ReferenceSpec | None = None
    robots: list[RobotSpec] = Field(min_length=1)
    design: DesignSpec
    simulation: SimulationSpec
    saturation: SaturationSpec = SaturationSpec()
    followers: FollowersSpec | None = None
    formation: FormationSpec | None = None
    string_stability: StringStabilitySpec | None = None
    noise: NoiseSection | None = None
    delay: DelaySection | None = None
    safety: SafetySpec | None = None
    obstacles: list[ObstacleSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _references(self):
        own = [r.reference is not None for r in self.robots]
        if self.reference is None and not all(own):
            raise ValueError(f"robots[{own.index(False)}] has no reference: give a [reference] section (shared by every "
                             "robot) or a `reference` table for every robot")
        if any(own) and self.followers is not None:
            raise ValueError("robots[k].reference makes a team of independent trackers, but a platoon's followers follow "
                             "their predecessors: remove the robots' references (the leader tracks [reference])")
        return self

    def reference_specs(self) -> list:
        """The reference section each robot tracks: its own, else the shared [reference]."""
        return [r.reference if r.reference is not None else self.reference for r in self.robots]

    @property
    def team(self) -> bool:
        """True when the robots carry their own references (a team of independent trackers)."""
        return any(r.reference is not None for r in self.robots)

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
        per_sample = 16 if self.safety is None else 20  # a filter records the nominal u and its change too
        values = self.simulation.n_records * self.simulation.batch * self.n_robots * per_sample
        if values > MAX_RECORDED_VALUES:
            raise ValueError(
                f"the recorded samples would need {values * 8 / 2**30:.1f} GiB; raise simulation.record_interval, "
                "or lower simulation.batch or the number of robots"
            )
        for spec in self.reference_specs():
            if isinstance(spec, WaypointsRef) and self.simulation.t_final > spec.times[-1]:
                raise ValueError(
                    f"simulation.t_final ({self.simulation.t_final:g}) is past the last waypoint time "
                    f"({spec.times[-1]:g}); add waypoints or shorten t_final"
                )
        return self

    @model_validator(mode="after")
    def _adaptive_step(self):
        g = self.followers.robust_gain if self.followers is not None else None
        if g is not None and g.law == "sigma" and g.rate * g.sigma * self.simulation.dt >= 2.0:
            raise ValueError(f"followers.robust_gain: rate·sigma·dt = {g.rate * g.sigma * self.simulation.dt:.3g} ≥ 2: "
                             "RK4 would drive Θ̂ below 0 (reversing the robust term); lower rate or sigma, or "
                             "simulation.dt")
        return self

    @model_validator(mode="after")
    def _safe(self):
        if self.obstacles and self.safety is None:
            raise ValueError("[[obstacles]] need a [safety] section (radius = Dₛ, the smallest distance between robot "
                             "centres): without the filter nothing keeps the robots away from them")
        if self.simulation.engine == "numba" and self.safety is not None and self.safety.mode != "centralised":
            raise ValueError("simulation.engine = \"numba\": the compiled kernel runs the centralised safety filter "
                             "only; set safety.mode = \"centralised\" or engine = \"auto\" (the numpy engine runs "
                             "the decentralised one)")
        if self.safety is None:
            return self
        if self.delay is not None:
            raise ValueError("[safety] is not available in a [delay] run (Chapter 4's law measures late, the filter "
                             "acts now): remove one of the two sections")
        a, u_max = self.safety.acceleration, self.saturation.u_max
        if a is None and u_max is None:
            raise ValueError("safety.acceleration is missing: the braking acceleration [m/s²] every robot can count on "
                             "(the barrier assumes it); set it, or set saturation.u_max (its default)")
        for limit in ("u_max", "a_max"):
            bound = getattr(self.saturation, limit)
            braking = a if a is not None else u_max
            if bound is not None and braking > bound:
                raise ValueError(f"safety.acceleration ({braking:g} m/s²{'' if a is not None else ', from u_max'}) exceeds "
                                 f"saturation.{limit} ({bound:g}): the filter would count on braking the robots cannot "
                                 f"do; set safety.acceleration to {bound:g} or less")
        from ..safety import clearance
        from ..safety.neighbours import pairs_within

        p = self.initial_states()[0, :, :2]
        i, j = pairs_within(p, self.safety.radius)
        if len(i):
            k = int(np.argmin(np.linalg.norm(p[i] - p[j], axis=-1)))
            raise ValueError(f"robots {i[k] + 1} and {j[k] + 1} start {np.linalg.norm(p[i[k]] - p[j[k]]):.4g} m apart, "
                             f"closer than safety.radius = {self.safety.radius:g} m; move them apart or lower the radius")
        if self.obstacles:
            gap = clearance(p, tuple(o.build() for o in self.obstacles), self.safety.radius / 2)
            if float(gap.min()) < 0:
                k = int(np.argmin(gap))
                raise ValueError(f"robot {k + 1} starts inside an obstacle (its disc of radius safety.radius/2 overlaps "
                                 f"it by {-float(gap[k]):.4g} m); move the robot or the obstacle")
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
        speed = self.reference_top_speed()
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

    def reference_top_speed(self) -> float:
        """The references' largest speed on [0, t_final], sampled (at most 10⁴ + 1 instants)."""
        sim = self.simulation
        starts = [max(0.0, spec.times[0]) for spec in self.reference_specs() if isinstance(spec, WaypointsRef)]
        t = np.linspace(max(starts, default=0.0), sim.t_final, min(sim.n_steps, 10_000) + 1)
        return float(np.max(np.linalg.norm(self.build_reference().evaluate(t)[1], axis=-1)))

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
        specs = [("reference", self.reference)] + [(f"robots[{i}].reference", r.reference)
                                                   for i, r in enumerate(self.robots) if r.reference is not None]
        for where, spec in specs:
            if isinstance(spec, CircleRef):
                out.append((f"{where}.phase", spec.phase))
            if isinstance(spec, HarmonicRef):
                out += [(f"{where}.phase[{i}]", p) for i, p in enumerate(spec.phase)]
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
    def to_toml(self) -> str:
        """The scenario as TOML text: the keys it was given (defaults left out), so that
        ``load_scenario(sc.to_toml()) == sc``; comments and the key order of the original file are
        not kept.  run.nc and sweep.nc carry it as ``scenario_toml``."""
        from .._toml import dumps

        return dumps(self.model_dump(mode="python", exclude_unset=True, exclude_none=True))

    def build_reference(self) -> refs.Reference:
        """The shared reference, or for a team (robots with their own) a
        :class:`cortege.signals.references.Team` of one reference per robot."""
        if not self.team:
            return self.reference.build()
        return refs.Team(tuple(spec.build() for spec in self.reference_specs()))

    def build_safety(self):
        """A new :class:`cortege.safety.SafetyFilter` for one run (its counters start at zero), or
        None without [safety].  Without ``safety.cutoff`` the filter grows its cutoff from the
        speeds it sees (:attr:`cortege.safety.SafetyFilter.effective_cutoff`), so a pair cannot
        enter it already closing faster than it can brake."""
        if self.safety is None:
            return None
        from ..safety import SafetyFilter

        s = self.safety
        a = s.acceleration if s.acceleration is not None else self.saturation.u_max
        return SafetyFilter(radius=s.filter_radius, acceleration=a, gain=s.gain, mode=s.mode, cutoff=s.cutoff,
                            obstacles=tuple(o.build() for o in self.obstacles), bias=s.bias)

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
        start = np.broadcast_to(state_from_planar(pos0, vel0), (len(self.robots), 4)).copy()  # heading and speed
        members = ref.members if self.team else (ref,) * len(self.robots)
        for k, member in enumerate(members):  # at rest: face where the move goes
            if start[k, 3] == 0.0 and isinstance(member, refs.Move) and np.any(member.goal != member.start):
                d = member.goal - member.start
                start[k, 2] = math.atan2(d[1], d[0])
        nominal = np.array([[r.x, r.y, start[k, 2] if r.theta is None else r.theta,
                             start[k, 3] if r.v is None else r.v] for k, r in enumerate(self.robots)])
        if self.followers is not None and len(self.robots) == 1:
            nominal = self._formation_start(nominal[0])
        sim = self.simulation
        x0 = np.broadcast_to(nominal, (sim.batch,) + nominal.shape).copy()
        if sim.batch > 1 and sim.initial_spread > 0:
            rng = np.random.default_rng(sim.seed)
            x0[1:, :, :2] += rng.normal(0.0, sim.initial_spread, size=x0[1:, :, :2].shape)
        return x0
