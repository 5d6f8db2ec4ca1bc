"""The run protocol: what every run kind's result offers, and what a run kind registers.

A run kind is one module of :mod:`cortege.runs` that defines a frozen result dataclass deriving
from :class:`RunResult` and a :class:`RunKind` named ``KIND``; :mod:`cortege.runs` keys them on
:attr:`cortege.scenario.Scenario.kind`.  Everything that renders or collects runs (the front door
:func:`cortege.run`, the CLI, sweeps, ``cortege reproduce``) goes through this protocol and never
asks which kind it holds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .. import plots
import numpy as np

from ..io import THESIS_REFERENCE, check_output_folder, scenario_toml, to_dataset, write_run_files


class RunResult:
    """The protocol of a run's result (a mixin for the run kinds' frozen dataclasses).

    A run kind's result has the attributes ``scenario``, ``dataset`` (the xarray Dataset written
    as ``run.nc``), ``trajectory``, ``verdict`` (:class:`cortege.analysis.verdict.Verdict`),
    ``metrics`` and ``timings``, and implements :meth:`summary`, :meth:`figure_makers`,
    :meth:`detail_lines` and :meth:`scalars`; the rest is shared here.
    """

    # ---- what each kind implements
    def summary(self) -> dict:
        """The dict written to ``summary.json``."""
        raise NotImplementedError

    def figure_makers(self, label: str = "") -> dict[str, Callable]:
        """``{name: draw}``, each ``draw()`` returning one matplotlib Figure (``name.png``)."""
        raise NotImplementedError

    def detail_lines(self) -> list[str]:
        """The run kind's numbers, as ``cortege run`` prints them after the verdict."""
        raise NotImplementedError

    def scalars(self) -> dict[str, float]:
        """Scalar results (NaN where not applicable): ``certified``, ``bounds_applicable``,
        ``envelope_respected`` (every bound that applies held), ``max_u_norm``,
        ``simulated_error`` (worst steady-state ‖e_p‖), with a safety filter ``min_separation``
        (min ‖pᵢ − pⱼ‖ − Dₛ) and ``intervention_rate``, and, where the run has one, ``bound``."""
        raise NotImplementedError

    # ---- shared
    def _verdict_scalars(self) -> dict[str, float]:
        v = self.verdict
        safety = getattr(self, "safety", None)
        return {"certified": float(v.certified), "bounds_applicable": float(v.bounds_applicable),
                "envelope_respected": math.nan if v.bounds_hold is None else float(v.bounds_hold),
                "max_u_norm": float(max(self.metrics["max_u_norm"])),
                "simulated_error": float(max(self.metrics["steady_state_position_error"])),
                "min_separation": math.nan if safety is None else safety.min_separation,
                "intervention_rate": math.nan if safety is None else safety.intervention_rate}

    def report_lines(self) -> list[str]:
        """The verdict's headline and notes, the run kind's numbers, a count of the bound checks."""
        v = self.verdict
        lines = [v.headline()]
        notes = v.notes[len(v.alarms):]  # the alarms are in the headline already
        shown = notes[1:9] if not v.certified else notes[:8]
        lines += [f"  note: {n}" for n in shown]
        rest = len(notes) - len(shown) - (0 if v.certified else 1)
        if rest > 0:
            lines.append(f"  … {rest} more notes in summary.json (verdict.notes)")
        lines += self.detail_lines()
        lines += self.safety_lines()
        if v.bounds:
            counts: dict[str, int] = {}
            for b in v.bounds:
                counts[b.status] = counts.get(b.status, 0) + 1
            order = ("holds", "vacuous", "not applicable", "violated")
            text = ", ".join(f"{counts[k]} {k if k != 'violated' else 'VIOLATED'}" for k in order if k in counts)
            lines.append(f"bound checks: {text} (verdict.bounds in summary.json)")
        return lines

    def _safety_figure_makers(self, label: str = "") -> dict:
        """With a safety filter: the paths with obstacles and interventions, and the separation."""
        r = getattr(self, "safety", None)
        if r is None:
            return {}
        ds, tag = self.dataset, f"{label}: " if label else ""
        obstacles = tuple(o.build() for o in self.scenario.obstacles)
        return {
            "safety_paths": lambda: plots.safety_paths(ds, obstacles, r.radius, f"{tag}paths, obstacles and where the "
                                                                              "safety filter acted"),
            "separation": lambda: plots.separation(ds, r.radius, f"{tag}separation against Dₛ = {r.radius:g} m",
                                                   r.without_filter, obstacles),
        }

    def safety_lines(self) -> list[str]:
        """What the safety filter did (no lines without one): separation with and without it,
        interventions, infeasible steps, deadlocks and its cost."""
        r = getattr(self, "safety", None)
        if r is None:
            return []

        def sep(gap, clear):
            text = ("no pair of robots" if gap == float("inf") else
                    f"min distance − Dₛ = {gap:.4g} m" + ("" if gap >= 0 else " (COLLISION)"))
            if clear is not None:
                text += f", min obstacle clearance = {clear:.4g} m" + ("" if clear >= 0 else " (COLLISION)")
            return text

        lines = [f"safety filter ({r.mode}, Dₛ = {r.radius:g} m, cutoff {r.cutoff:.3g} m): "
                 f"{sep(r.min_separation, r.min_clearance)}; changed u on {100 * r.intervention_rate:.3g} % of "
                 f"robot-steps; infeasible {r.infeasible_steps}, safe stops {r.safe_stops}; deadlocks: "
                 f"{', '.join(f'robot {k}' for k in r.deadlocks) or 'none'}; "
                 f"{1e3 * r.step_time_p50:.3g} ms/step (p99 {1e3 * r.step_time_p99:.3g} ms)"]
        w = r.without_filter
        if w is not None:
            if "diverged" in w:
                lines.append(f"  without the filter: {w['diverged']}")
            else:
                gap = w["min_separation_m"] if w["min_separation_m"] is not None else float("inf")
                lines.append(f"  without the filter: {sep(gap, w['min_obstacle_clearance_m'])}; "
                             f"RMS ‖e_p‖ {w['rms_position_error']:.4g} m (with: {r.error_rms:.4g} m), final "
                             f"{w['final_position_error']:.4g} m (with: {r.error_final:.4g} m)")
        return lines

    def drawn_bounds(self, *names: str) -> np.ndarray:
        """Per robot (the dataset's robot order), whether the figures draw the bound named by one of
        ``names`` (a bound row's name, or the start of one): only where the verdict has such a row
        for the robot and every such row applies in this run and is not vacuous.  So a figure never
        shows as certified a bound the console and summary.json call not applicable or vacuous."""
        n = self.dataset.sizes["robot"]
        drawn, seen = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        for b in self.verdict.bounds if self.verdict is not None else ():
            if not b.name.startswith(names):
                continue
            robots = slice(None) if b.robot is None else b.robot - 1
            seen[robots] = True
            drawn[robots] &= b.applicable and not b.vacuous
        return drawn & seen

    def figures(self, label: str = "", only=None) -> dict:
        """The run's figures, drawn (``only``: just these names), as matplotlib Figures."""
        makers = {**self.figure_makers(label), **self._safety_figure_makers(label)}
        unknown = sorted(set(only or ()) - set(makers))
        if unknown:
            raise ValueError(f"no figure {unknown[0]!r} in a {self.scenario.kind} run; choose from {', '.join(makers)}")
        return {name: plots.thin_lines(draw()) for name, draw in makers.items() if only is None or name in only}

    def plot(self, name: str | None = None):
        """One figure by name (the file ``name.png`` that :meth:`write` writes), or all of them as
        ``{name: Figure}`` when ``name`` is None."""
        if name is None:
            return self.figures()
        return self.figures(only=(name,))[name]

    def write_figures(self, out: str | Path, label: str = "", prefix: str = "", only=None) -> dict[str, Path]:
        """Draw the figures and write each as ``out/<prefix><name>.png``, atomically."""
        out = Path(out)
        return {name: plots.save_figure(fig, out / f"{prefix}{name}.png")
                for name, fig in self.figures(label, only).items()}

    def write(self, out: str | Path, figures: bool = True, report: bool = True) -> list[Path]:
        """Write ``run.nc``, the figures, ``report.html`` (:func:`cortege.report_html.write_run_report`,
        embedding the PNGs just written, and no animation: an ``animation.gif`` in ``out`` may be an
        earlier run's) and ``summary.json`` (last: it marks a complete run) into ``out``, each
        atomically; returns the paths written."""
        from ..report_html import write_run_report

        check_output_folder(out, name="out =")

        def write_report(folder, drawn):
            return write_run_report(folder, self, animation=False, figures=drawn)

        return write_run_files(out, self.dataset, self.summary(), self.write_figures if figures else None,
                               write_report if report else None)

    def animate(self, path: str | Path, **kw):
        """Write an animation of this run to ``path`` (``.gif``, or ``.mp4`` with the extra ``video``)
        and return its :class:`cortege.animation.Animation`; the keywords are those of
        :func:`cortege.animation.animate` (fps, speed, follow, member, window, trail, size, …)."""
        from ..animation import animate

        return animate(self, path, **kw)

    def to_pandas(self):
        """The recorded run as a tidy ``pandas.DataFrame``: one row per time × batch member × robot,
        a column per recorded variable (variables without a robot or batch axis, such as the
        reference, repeated along it); per-run counters without a time axis are left out."""
        ds = self.dataset
        names = [n for n, var in ds.data_vars.items() if "time" in var.dims]
        return ds[names].to_dataframe().reset_index()

    def _repr_html_(self) -> str:
        """Jupyter: the verdict, the key numbers and the figures (PNG, embedded):
        :func:`cortege.report_html.run_fragment`, coloured by the rule report.html uses."""
        from ..report_html import run_fragment

        return run_fragment(self, dpi=72)


def run_dataset(scenario, trajectory, offsets=None):
    """The recorded run as the Dataset of ``run.nc``: the trajectory, the reference at the recorded
    times and, for a platoon (``offsets``), each robot's desired offset to its predecessor
    (``dx``, ``dy``; 0 for the leader).  Global attributes: ``title``, ``scenario``, ``thesis``
    (when the scenario states an example), ``references`` (the thesis, and that example) and
    ``scenario_toml``, the scenario as TOML text (:func:`cortege.io.scenario_toml`: it parses back
    to the same scenario); :func:`cortege.io.write_dataset` adds the rest of CF's."""
    t = trajectory.time
    thesis = scenario.thesis
    title = f"cortege run of the scenario {scenario.name}" + (f" (thesis {thesis})" if thesis else "")
    ds = to_dataset(trajectory, scenario.build_reference().evaluate(t)[0], attrs={
        "title": title, "scenario": scenario.name, "thesis": thesis,
        "references": THESIS_REFERENCE + (f"; {thesis}" if thesis else ""),
        "scenario_toml": scenario_toml(scenario)})
    if offsets is not None:
        d = np.concatenate((np.zeros((t.size, 1, 2)), offsets.evaluate(t)[0]), axis=1)  # the leader has none
        for k, axis in enumerate("xy"):
            ds[f"d{axis}"] = (("time", "robot"), d[..., k],
                              {"long_name": f"desired offset d_{axis} to the predecessor", "units": "m"})
    return ds


def simulate_loop(scenario, loop, noise=True, record_interval="scenario"):
    """Integrate ``loop`` from the scenario's initial states on its grid, engine and (with
    ``noise``) its measurement noise stream; ``record_interval`` other than ``"scenario"``
    overrides the scenario's."""
    from ..simulator import simulate

    sim = scenario.simulation
    every = sim.record_interval if record_interval == "scenario" else record_interval
    return simulate(loop, scenario.initial_states(), dt=sim.dt, t_final=sim.t_final,
                    record_interval=every, divergence_bound=sim.divergence_bound,
                    noise=scenario.noise_stream() if noise else None, engine=sim.engine)


#: the run without the filter is recorded at every step (so its collisions are not missed between
#: samples) while that stays below this many robot-steps
EVERY_STEP_COMPARISON = 20_000_000


def safety_report_for(scenario, loop, trajectory, dataset, offsets=None):
    """The :class:`cortege.analysis.safety.SafetyReport` of a run whose loop has a safety filter
    (None without one).  With ``safety.compare`` the same loop is run once more without the filter
    (same initial states and noise seed), for the with/without columns; a run that diverges
    without the filter is reported as such."""
    import dataclasses

    from ..analysis.safety import safety_report
    from ..errors import SimulationDiverged

    if getattr(loop, "safety", None) is None:
        return None
    without = None
    if scenario.safety.compare:
        sim = scenario.simulation
        dense = sim.n_steps * sim.batch * scenario.n_robots <= EVERY_STEP_COMPARISON
        try:
            bare = simulate_loop(scenario, dataclasses.replace(loop, safety=None),
                                 record_interval=None if dense else "scenario")
            without = run_dataset(scenario, bare, offsets)
        except SimulationDiverged as exc:
            without = str(exc)
    report = safety_report(dataset, trajectory, loop.safety, None if isinstance(without, str) else without,
                           radius=scenario.safety.radius, chained=hasattr(loop, "offsets"))
    if isinstance(without, str):
        report = dataclasses.replace(report, without_filter={"diverged": without})
    return report


@dataclass(frozen=True)
class RunKind:
    """One run kind: how to run a scenario of that kind, how to certify it without simulating
    (the run's verdict's certificates), and one sweep point's scalars.

    run         : ``scenario -> RunResult``
    certify     : ``scenario -> list[CertificateCheck]`` (may raise InfeasibleDesign / SolverFailure)
    sweep_point : ``(scenario, simulate) -> {quantity: value}`` of :data:`cortege.sweep.QUANTITIES`
    control     : ``scenario -> (loop, list[CertificateCheck])``: the closed loop with the gains the
                  run designs, and its certificates, without simulating (:func:`cortege.controller`)
    loop_of     : ``result -> loop``: the loop a finished run simulated, from its designed gains
    """

    name: str
    run: Callable
    certify: Callable
    sweep_point: Callable
    control: Callable
    loop_of: Callable


def sweep_point_by_running(kind_certify: Callable, kind_run: Callable) -> Callable:
    """The sweep point of a kind whose simulated scalars are its run's :meth:`RunResult.scalars`
    (without simulation: whether every certificate holds)."""

    def point(scenario, simulate: bool) -> dict:
        if not simulate:
            return {"certified": float(all(c.certified for c in kind_certify(scenario)))}
        return kind_run(scenario).scalars()

    return point
