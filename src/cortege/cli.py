"""The ``cortege`` command.

User mistakes (a malformed scenario, an infeasible design, a diverging run) end in one
line on stderr and exit status 2; set ``CORTEGE_DEBUG=1`` to see the traceback.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import click
import numpy as np

from ._version import __version__
from .errors import CortegeError

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


class _Group(click.Group):
    """Turns cortege's own errors into one line on stderr."""

    def invoke(self, ctx):
        from .errors import SweepInterrupted

        try:
            return super().invoke(ctx)
        except SweepInterrupted as exc:
            click.echo(f"cortege: {exc}", err=True)
            ctx.exit(EXIT_INTERRUPTED)
        except KeyboardInterrupt:
            click.echo("cortege: interrupted; files are written atomically at the end, so nothing half-written "
                       "was left (a sweep keeps its finished points)", err=True)
            ctx.exit(EXIT_INTERRUPTED)
        except (CortegeError, ValueError) as exc:
            if os.environ.get("CORTEGE_DEBUG"):
                raise
            click.echo(f"cortege: error: {exc}", err=True)
            ctx.exit(EXIT_USER_ERROR)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="cortege")
def main() -> None:
    """Design, certify and simulate formation control of unicycle platoons (LMI synthesis)."""


# --------------------------------------------------------------------------- run / validate
#: a scenario argument: a TOML path or a shipped scenario's name (a str, so that load_scenario
#: looks the name up; a folder of that name, such as an earlier --out, is not taken for it)
SCENARIO = click.argument("scenario", type=str, metavar="SCENARIO")


@main.command()
@SCENARIO
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: runs/<scenario name>).")
@click.option("--no-figures", is_flag=True, help="Write summary.json, run.nc and report.html only (no PNG figures).")
@click.option("--json", "as_json", is_flag=True, help="Print summary.json instead of the report lines.")
@click.option("--animate", "animate", is_flag=True,
              help="Also write animation.gif of the run (cortege animate makes other kinds, e.g. an MP4).")
def run(scenario: str, out: Path | None, no_figures: bool, as_json: bool, animate: bool) -> None:
    """Design the scenario's controller, simulate it, write summary.json, run.nc and figures.

    SCENARIO is a TOML file or the name of a shipped scenario (e.g. swap-8)."""
    from .io import check_output_folder, dumps, untouched_files
    from .runs import run as run_scenario
    from .scenario import load_scenario
    from .simulator.integrate import SHOW_PROGRESS

    t0, started = time.perf_counter(), time.time()
    sc = load_scenario(scenario)
    out = out or Path("runs") / sc.name
    check_output_folder(out)
    # progress for long runs, on a terminal (a tqdm bar) or not (a plain line every few seconds,
    # cortege.progress); short runs stay quiet either way
    long_run = sc.simulation.n_steps * sc.simulation.batch * sc.n_robots > 5_000_000
    SHOW_PROGRESS.set(bool(long_run))
    if not as_json:
        _echo_advisories(sc)
    result = run_scenario(sc, out=out, figures=not no_figures)
    movie = None
    if animate:
        from .animation import animate as make_animation

        from .report_html import write_run_report, written_figures

        movie = make_animation(result, out / "animation.gif")
        # now with the animation; the figures are this run's (written just now), none with --no-figures
        write_run_report(out, result, movie.path, figures={} if no_figures else written_figures(out, result))
    left = untouched_files(out, started)
    if left:  # on stderr, so also with --json
        names = ", ".join(f.name for f in left[:8]) + (f", … ({len(left)} in all)" if len(left) > 8 else "")
        click.echo(f"cortege: warning: {out} also holds files this run did not write (an earlier run's?): {names}",
                   err=True)
    if as_json:
        click.echo(dumps(result.summary()))
        return
    click.echo("\n".join(result.report_lines()))
    if movie is not None:
        _echo_animation(movie)
    click.echo(f"wrote {out}/ in {time.perf_counter() - t0:.2f} s (simulation {result.timings['simulate']:.2f} s)")


def _echo_advisories(sc) -> None:
    """The scenario's advisories (:meth:`cortege.scenario.Scenario.advisories`) on stderr."""
    for line in sc.advisories():
        click.echo(f"cortege: warning: {line}", err=True)


def _echo_animation(movie) -> None:
    for note in movie.notes:
        click.echo(f"cortege: warning: {note}", err=True)
    click.echo(f"wrote {movie.path}: {movie.frames} frames at {movie.fps:g} fps, {movie.speed:g}× real time, "
               f"t = {movie.time_span[0]:g}–{movie.time_span[1]:g} s, in {movie.render_seconds:.1f} s")


@main.command("animate")
@click.argument("run_dir", type=click.Path(path_type=Path), metavar="RUN_DIR")
@click.option("--out", "out", type=click.Path(path_type=Path), required=True,
              help="The animation: FILE.gif (Pillow) or FILE.mp4 (pip install 'cortege[video]').")
@click.option("--fps", type=float, default=20.0, show_default=True,
              help="Frames per second (a GIF plays exactly at 1, 2, 4, 5, 10, 20, 25 or 50).")
@click.option("--speed", type=float, default=None,
              help="Simulated seconds per second shown (default: the whole run in at most 20 s, real time if shorter).")
@click.option("--follow", is_flag=True, help="Keep the leader (a team: the robots' mean) in the middle of a fixed window.")
@click.option("--window", type=float, default=None,
              help="With --follow: the window's width [m] (default: what holds the whole formation).")
@click.option("--member", type=int, default=0, show_default=True, help="The batch member shown (0: the nominal run).")
def animate_cmd(run_dir: Path, out: Path, fps: float, speed: float | None, follow: bool, window: float | None,
                member: int) -> None:
    """Animate a run folder written by `cortege run` (its run.nc and summary.json): the robots with
    their headings and trails, the references, the formation links, safety discs and obstacles, a
    time stamp and the run's verdict."""
    import xarray as xr

    from .animation import (animate, check_fps, check_member, check_path, check_speed, check_window,
                            find_run_file)

    nc = find_run_file(run_dir, name="RUN_DIR")
    _, fmt = check_path(out, name="--out")
    check_fps(fps, fmt, name="--fps")
    check_speed(speed, name="--speed")
    check_window(window, name="--window", follow=follow, follow_name="--follow")
    with xr.open_dataset(nc, decode_times=False, decode_timedelta=False) as ds:
        check_member(member, int(ds.sizes.get("batch", 1)), name="--member")
    _echo_animation(animate(run_dir, out, fps=fps, speed=speed, follow=follow, window=window, member=member))


@main.command()
@SCENARIO
def validate(scenario: str) -> None:
    """Check a scenario (a TOML file or a shipped scenario's name) without running it."""
    from .scenario import load_scenario

    sc = load_scenario(scenario)
    _echo_advisories(sc)  # what cortege run would warn about (angles in degrees, …)
    kind = f"platoon of {sc.n_robots}" if sc.followers is not None else f"{sc.n_robots} robot(s)"
    click.echo(
        f"{scenario}: valid — {kind}, {sc.simulation.n_steps} steps, "
        f"theorem {sc.design.theorem}, {'given' if sc.design.gain else 'synthesised'} gain"
    )


# --------------------------------------------------------------------------- design / certify
def _print_certificate(cert, as_json: bool, extra: dict | None = None, search=None) -> None:
    """A certificate as JSON (``to_dict()`` with ``extra`` and the b search) or as its report lines."""
    if as_json:
        _echo_json(cert.to_dict() | ({"b_search": search.to_dict()} if search is not None else {}) | (extra or {}))
        return
    lines = cert.report_lines()
    if search is not None:
        edge = " (at the edge of the range: the bound still falls there)" if search.at_edge else ""
        lines.append(f"  b search over [{search.b_range[0]:g}, {search.b_range[1]:g}]: best b = {cert.spec.b:.6g}{edge}")
    lines += [f"  {k}: {v}" for k, v in (extra or {}).items()]
    click.echo("\n".join(lines))


#: The options every design/certify/margin command shares, declared once.
_JSON = click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
_SOLVER = click.option("--solver", type=click.Choice(["CLARABEL", "SCS"], case_sensitive=False), default="CLARABEL",
                       help="Conic solver of the LMIs (the certificate is re-verified in numpy either way).")
_MARGIN = click.option("--margin", type=float, default=1e-6, show_default=True, help="Strictness margin of the LMIs.")
_GAIN = click.option("--gain", "gain", required=True, help="'k1,k2' for K = [k1·I, k2·I], or 8 numbers row by row.")


def _options(*opts):
    """Apply click options in the order listed (the first is the first in --help)."""
    def apply(f):
        for opt in reversed(opts):
            f = opt(f)
        return f
    return apply


def _echo_json(payload) -> None:
    from .io import dumps

    click.echo(dumps(payload))


_spec_options = _options(
    _JSON, _MARGIN, _SOLVER,
    click.option("--alpha", type=float, required=True, help="Decay rate α of V = eᵀPe [1/s]."),
    click.option("--eta", type=float, default=None, help="Bound η on ‖Ke‖ [m/s²]: selects Theorem 2.2."),
    click.option("--mu1", type=float, default=None, help="Position-error envelope μ₁ [m] (Thm 2.2)."),
    click.option("--mu2", type=float, default=None, help="Velocity-error envelope μ₂ [m/s] (Thm 2.2)."),
)


@main.group()
def design() -> None:
    """Synthesise a gain with the LMIs of a theorem."""


@design.command("tracking")
@_spec_options
def design_tracking_cmd(alpha, eta, mu1, mu2, solver, margin, as_json) -> None:
    """Theorem 2.1 (--alpha) or 2.2 (--alpha --eta --mu1 --mu2)."""
    from .design import TrackingSpec, design_tracking

    cert = design_tracking(TrackingSpec(alpha, eta, mu1, mu2), solver=solver.upper(), margin=margin)
    _print_certificate(cert, as_json)
    if not cert.certified:
        sys.exit(1)


# --------------------------------------------------------------------------- string stability (spacing policies)
@design.command("string")
@click.option("--policy", type=click.Choice(["constant", "headway", "cacc", "leader-predecessor"]), required=True,
              help="What each follower keeps to its predecessor (docs/spacing.md).")
@click.option("--gain", "gain", default=None, help="'k1,k2' for K = [k1·I, k2·I], or 8 numbers; certify this K.")
@click.option("--headway", type=float, default=None, help="Time headway h [s] (headway, cacc).")
@click.option("--comm-delay", "comm_delay", type=float, default=None, help="Link delay θ [s] of cacc.")
@click.option("--c1", type=float, default=None, help="Weight C1 of the leader's signals (leader-predecessor).")
@click.option("--synthesise", is_flag=True, help="Design K by the LMI (decay α, γ = 1; Theorem 2.2 with --eta).")
@click.option("--alpha", type=float, default=None, help="Decay rate α [1/s] (with --synthesise).")
@click.option("--eta", type=float, default=None, help="Bound η on ‖u‖ [m/s²] (with --mu1 --mu2).")
@click.option("--mu1", type=float, default=None, help="Position-error envelope μ₁ [m].")
@click.option("--mu2", type=float, default=None, help="Velocity-error envelope μ₂ [m/s].")
@_SOLVER
@_JSON
def design_string_cmd(policy, gain, headway, comm_delay, c1, synthesise, alpha, eta, mu1, mu2, solver, as_json) -> None:
    """String stability of a spacing policy: the certified peak gain, ‖g‖₁ and minimum headway of
    a given K (--gain), or a K synthesised by the LMI (--synthesise --alpha …)."""
    from .analysis.spacing import certify_string
    from .design.string import design_string
    from .spacing import SpacingPolicy

    if synthesise == (gain is not None):
        raise click.UsageError("give --gain K to certify it, or --synthesise --alpha A to design one")
    if synthesise and alpha is None:
        raise click.UsageError("--synthesise needs --alpha (the decay rate)")
    if not synthesise and any(x is not None for x in (alpha, eta, mu1, mu2)):
        raise click.UsageError("--alpha, --eta, --mu1, --mu2 belong to --synthesise")
    given = {k: v for k, v in (("headway", headway), ("comm_delay", comm_delay), ("c1", c1)) if v is not None}
    spacing = SpacingPolicy(policy, **given)
    design = None
    if synthesise:
        design = design_string(spacing, alpha, eta=eta, mu1=mu1, mu2=mu2, solver=solver.upper())
        K = design.K
    else:
        K = _parse_gain(gain)
    cert = certify_string(spacing, K)
    if as_json:
        _echo_json(cert.to_dict() | ({"design": design.to_dict()} if design is not None else {}))
    else:
        click.echo("\n".join((design.report_lines() if design is not None else []) + cert.report_lines()))
    if not cert.string_stable or (design is not None and not design.certified):
        sys.exit(1)


# --------------------------------------------------------------------------- noise (Theorem 2.3)
def _interval(text: str | None, name: str) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{text!r} is not 'low,high'", param_hint=name) from None
    if not lo <= hi:
        raise click.BadParameter(f"low must be ≤ high; got {text!r}", param_hint=name)
    return lo, hi


def _noise_options(f):
    opts = [
        _JSON, _MARGIN, _SOLVER,
        click.option("--target", type=click.Choice(["position", "velocity"]), default="position", show_default=True,
                     help="Bound ‖e_p(∞)‖ (Theorem 2.3) or ‖e_v(∞)‖ (Remark 2.1)."),
        click.option("--b-range", "b_range", default=None,
                     help="'lo,hi': search b over this range instead of one --b (ē_p,min)."),
        click.option("--velocity-interval", default=None,
                     help="'lo,hi' of each velocity-noise component [m/s]; sets Δ_ev = 2·max(lo², hi²)."),
        click.option("--position-interval", default=None,
                     help="'lo,hi' of each position-noise component [m]; sets Δ_ep = 2·max(lo², hi²)."),
        click.option("--delta-v", type=float, default=None, help="Δ_ev = max ‖δ_v‖² [m²/s²]."),
        click.option("--delta-p", type=float, default=None, help="Δ_ep = max ‖δ_p‖² [m²]."),
        click.option("--b", "b", type=float, default=None, help="The scalar b of (2.28) (0 < b < b_f)."),
        click.option("--alpha", type=float, required=True, help="Decay rate α of V [1/s]."),
    ]
    for opt in opts:
        f = opt(f)
    return f


def _noise_spec(alpha, b, delta_p, delta_v, position_interval, velocity_interval, target, b_range):
    from .design.noise import NoiseSpec

    pi, vi = _interval(position_interval, "--position-interval"), _interval(velocity_interval, "--velocity-interval")
    if pi is not None:
        if delta_p is not None:
            raise click.UsageError("give --delta-p or --position-interval, not both")
        delta_p = 2 * max(pi[0] ** 2, pi[1] ** 2)
    if vi is not None:
        if delta_v is not None:
            raise click.UsageError("give --delta-v or --velocity-interval, not both")
        delta_v = 2 * max(vi[0] ** 2, vi[1] ** 2)
    if delta_p is None and delta_v is None:
        raise click.UsageError("give the noise bound: --delta-p/--delta-v or --position-interval/--velocity-interval")
    search = _interval(b_range, "--b-range")
    if (b is None) == (search is None):
        raise click.UsageError("give one of --b (one value) and --b-range (a line search)")
    return NoiseSpec(alpha, b if b is not None else search[0], delta_p or 0.0, delta_v or 0.0, target), search


@design.command("noise")
@click.option("--formulation", type=click.Choice(["well-posed", "thesis"]), default="well-posed", show_default=True,
              help="Minimise the bound itself (normalised), or Theorem 2.3's weighted objective as written.")
@click.option("--weights", default="-1,-2,1", show_default=True, help="Ω_β1, Ω_β2, Ω_γ1 (thesis formulation).")
@click.option("--eps0", type=float, default=2e-9, show_default=True, help="ε0 of R_r (thesis formulation).")
@_noise_options
def design_noise_cmd(formulation, weights, eps0, alpha, b, delta_p, delta_v, position_interval, velocity_interval,
                     b_range, target, solver, margin, as_json) -> None:
    """Theorem 2.3: the gain minimising the steady-state error bound under bounded noise."""
    from .design.noise import design_noise, search_b

    spec, search_range = _noise_spec(alpha, b, delta_p, delta_v, position_interval, velocity_interval, target, b_range)
    try:
        w = tuple(float(x) for x in weights.split(","))
    except ValueError:
        raise click.BadParameter(f"{weights!r} is not three numbers", param_hint="--weights") from None
    kw = {"formulation": formulation, "eps0": eps0, "weights": w, "solver": solver.upper(), "margin": margin}
    if search_range is None:
        cert, search = design_noise(spec, **kw), None
    else:
        search = search_b(spec, b_range=search_range, **kw)
        cert = search.best
    _print_certificate(cert, as_json, search=search)
    if not cert.certified:
        sys.exit(1)


def _parse_gain(text: str) -> np.ndarray:
    """``--gain`` text, 'k1,k2' or 8 numbers row by row, through the one gain reading
    (:func:`cortege.control.gain_matrix`)."""
    from .control import gain_matrix

    try:
        values = [float(v) for v in text.replace(";", ",").split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers", param_hint="--gain") from None
    if len(values) not in (2, 8):
        raise click.BadParameter(f"give 2 numbers 'k1,k2' (K = [k1·I, k2·I]) or 8 numbers (K row by row); got "
                                 f"{len(values)}", param_hint="--gain")
    try:
        return gain_matrix(values if len(values) == 2 else np.reshape(values, (2, 4)), name="--gain")
    except ValueError as exc:  # not finite
        raise click.BadParameter(str(exc), param_hint="--gain") from None


@main.group()
def certify() -> None:
    """Check whether a given gain satisfies a theorem's inequalities."""


@certify.command("tracking")
@_GAIN
@_spec_options
def certify_tracking_cmd(gain, alpha, eta, mu1, mu2, solver, margin, as_json) -> None:
    """Is K certified by Theorem 2.1/2.2 at this α, and what is the largest α it certifies?"""
    from .design import TrackingSpec, certify_gain, max_certified_alpha, spectral_alpha

    K = _parse_gain(gain)
    spec = TrackingSpec(alpha, eta, mu1, mu2)
    cert = certify_gain(K, spec, solver=solver.upper(), margin=margin)
    extra = {
        "max_alpha_theorem_2_1": spectral_alpha(K),
        f"max_alpha_theorem_{spec.theorem.replace('.', '_')}_lmi": max_certified_alpha(K, spec, solver=solver.upper()),
    }
    _print_certificate(cert, as_json, extra)
    if not cert.certified:
        sys.exit(1)


@certify.command("noise")
@_GAIN
@_noise_options
def certify_noise_cmd(gain, alpha, b, delta_p, delta_v, position_interval, velocity_interval, b_range, target,
                      solver, margin, as_json) -> None:
    """The smallest bound (2.33) Theorem 2.3 certifies for a given K (at --b, or the best over --b-range)."""
    from .design.noise import certify_noise_gain, search_b

    K = _parse_gain(gain)
    spec, search_range = _noise_spec(alpha, b, delta_p, delta_v, position_interval, velocity_interval, target, b_range)
    kw = {"solver": solver.upper(), "margin": margin}
    if search_range is None:
        cert, search = certify_noise_gain(K, spec, **kw), None
    else:
        search = search_b(spec, b_range=search_range, K=K, **kw)
        cert = search.best
    _print_certificate(cert, as_json, search=search)
    if not cert.certified:
        sys.exit(1)


# --------------------------------------------------------------------------- delay (Chapter 4)
def _delay_options(f):
    opts = [
        _JSON, _SOLVER,
        click.option("--b", "b", type=float, required=True, help="Bound on |dτ/dt| (4.11b), 0 ≤ b < 1."),
        click.option("--xi", type=float, required=True, help="ξ of Theorem 4.1 (rate ξ/2), 0 < ξ < α."),
        click.option("--alpha", type=float, required=True, help="α of Theorem 4.1."),
        _GAIN,
    ]
    for opt in opts:
        f = opt(f)
    return f


@design.command("delay")
@click.option("--tightest/--feasible", default=True, show_default=True,
              help="Minimise the radius (4.14) (P ⪰ I, min ς1 + hδ1), or return a feasible point.")
@click.option("--rho", type=float, default=0.0, show_default=True, help="ρ: bound on the predecessor's acceleration.")
@click.option("--h", "h", type=float, required=True, help="Delay bound h (4.11a) [s].")
@_delay_options
def design_delay_cmd(tightest, rho, h, gain, alpha, xi, b, solver, as_json) -> None:
    """Theorem 4.1: certify K under a delay τ ≤ h, |τ̇| ≤ b; radius (4.14) and rate ξ/2."""
    from .design.delay import DelaySpec, design_delay

    cert = design_delay(_parse_gain(gain), DelaySpec(alpha, xi, h, b, rho), tightest=tightest, solver=solver.upper())
    _print_certificate(cert, as_json)
    if not cert.certified:
        sys.exit(1)


@main.group()
def margin() -> None:
    """How much of a perturbation a gain tolerates."""


@margin.command("delay")
@_delay_options
def margin_delay_cmd(gain, alpha, xi, b, solver, as_json) -> None:
    """Largest h for which (4.12) is feasible, and the exact margin for a constant delay."""
    from .analysis.delay_margin import exact_constant_delay_margin
    from .design.delay import max_delay_bound

    K = _parse_gain(gain)
    exact = exact_constant_delay_margin(K)
    payload = {"lmi_h_max": max_delay_bound(K, alpha, xi, b, solver=solver.upper()), "for_b": b,
               "alpha": alpha, "xi": xi} | exact.to_dict()
    if as_json:
        _echo_json(payload)
        return
    h = payload["lmi_h_max"]
    click.echo(f"Theorem 4.1 (LMI 4.12) feasible up to h = {h:.4g} s (b = {b:g})" if h else
               f"Theorem 4.1 is infeasible for every h (b = {b:g})")
    if exact.tau is None:
        click.echo("constant delay: stable for every delay (no imaginary-axis crossing)")
    else:
        click.echo(f"constant delay: exact margin τ* = {exact.tau:.6g} s (crossing at ω = {exact.frequency:.6g} rad/s)")


@main.group()
def bounds() -> None:
    """Closed-form radii and the inverse questions (Theorems 4.2 and 4.3)."""


@bounds.command("dwell")
@click.option("--h", "h", type=float, required=True, help="Delay bound h [s].")
@click.option("--rho", type=float, required=True, help="ρ: bound on the predecessor's acceleration.")
@click.option("--epsilon", type=float, required=True, help="ε of Assumption 3.1 (4.4): ‖φ‖ ≤ εe^{−λt} per piece.")
@click.option("--lambda", "lam", type=float, required=True, help="λ of Assumption 3.1 (2λ > ξ).")
@click.option("--dwell", type=float, default=None, help="Dwell time T_d [s]: print the radius (4.29).")
@click.option("--average-dwell", type=float, default=None, help="Average dwell time T_a [s]: radius (4.34).")
@click.option("--chatter", type=float, default=None, help="Chatter bound N0 (with --average-dwell).")
@click.option("--radius", "target", type=float, default=None,
              help="Target radius: print the smallest T_d (or T_a with --chatter) that guarantees it.")
@click.option("--rule", type=click.Choice(["corrected", "thesis"]), default="corrected", show_default=True,
              help="σ from the corrected (4.24a) or as printed.")
@_delay_options
def bounds_dwell_cmd(h, rho, epsilon, lam, dwell, average_dwell, chatter, target, rule, gain, alpha, xi, b, solver,
                     as_json) -> None:
    """Radius for a (average) dwell time, or the dwell time for a radius, from Theorem 4.1's certificate."""
    from .design.delay import DelaySpec, design_delay
    from .analysis.dwell import constants

    asked = [x is not None for x in (dwell, average_dwell, target)]
    if sum(asked) != 1 and not (target is not None and chatter is not None and average_dwell is None):
        raise click.UsageError("give one of --dwell, --average-dwell (with --chatter), or --radius")
    if average_dwell is not None and chatter is None:
        raise click.UsageError("--average-dwell needs --chatter (N0)")
    cert = design_delay(_parse_gain(gain), DelaySpec(alpha, xi, h, b, rho), solver=solver.upper())
    if not cert.certified:
        raise click.ClickException(f"Theorem 4.1 did not certify the gain ({cert.status}); no radius follows")
    c = constants(cert.P, cert.varsigma1, cert.delta1, cert.delta2, h=h, alpha=alpha, xi=xi, rho=rho,
                  epsilon=epsilon, lam=lam, rule=rule)
    out = {"theorem_4_1": {"radius_4_14": cert.radius, "status": cert.status, "certified": cert.certified},
           "constants": c.to_dict()}
    if dwell is not None:
        out["dwell_time"], out["radius_4_29"] = dwell, c.dwell_radius(dwell)
    elif average_dwell is not None:
        out["average_dwell_time"], out["chatter"] = average_dwell, chatter
        out["radius_4_34"] = c.average_dwell_radius(average_dwell, chatter)
    elif chatter is None:
        out["radius"], out["smallest_dwell_time"] = target, c.dwell_for_radius(target)
    else:
        out["radius"], out["chatter"] = target, chatter
        out["smallest_average_dwell_time"] = c.average_dwell_for_radius(target, chatter)
    if as_json:
        _echo_json(out)
        return
    click.echo(f"σ ({rule}) = {c.sigma:.4g}, ς = {c.varsigma:.4g}, γ = {c.gamma:.4g}, ζ_f = {c.zeta_f:.4g}, "
               f"λ_min(P) = {c.lam_min:.4g}")
    for k in ("radius_4_29", "radius_4_34", "smallest_dwell_time", "smallest_average_dwell_time"):
        if k in out:
            v = out[k]
            click.echo(f"{k}: {v:.6g}" if v is not None else
                       f"{k}: none — the radius is below √(C/λ_min(P)) = {np.sqrt(c.level / c.lam_min):.4g}, "
                       "which no dwell time reaches")


# --------------------------------------------------------------------------- sweep
@main.command()
@click.argument("spec", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: sweeps/<spec name>). Re-running resumes from it.")
@click.option("--scheduler", default=None, help="Address of a Dask distributed scheduler (tcp://host:port).")
@click.option("--workers", type=click.IntRange(1, 1024), default=None,
              help="Local worker processes (default: one per core).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def sweep(spec: Path, out: Path | None, scheduler: str | None, workers: int | None, no_progress: bool) -> None:
    """Run a parameter sweep (grid or random) over a scenario; results in OUT/sweep.nc."""
    from .sweep import load_spec, run_sweep

    sp = load_spec(spec)
    out = out or Path("sweeps") / spec.stem
    t0 = time.perf_counter()
    res = run_sweep(sp, out, spec_dir=spec.parent, scheduler=scheduler, workers=workers, progress=not no_progress)
    n = int(np.prod([v for v in res.dataset.sizes.values()]))
    bad = int((res.dataset["status"] != "ok").sum())
    click.echo(f"{n} points ({res.computed} computed, {res.reused} reused){f', {bad} invalid or failed' if bad else ''}; "
               f"wrote {out / 'sweep.nc'} in {time.perf_counter() - t0:.1f} s")
    for line in _failed_points(sp, out)[:FAILED_SHOWN]:
        click.echo(f"  {line}")
    if bad > FAILED_SHOWN:
        click.echo(f"  … {bad - FAILED_SHOWN} more: status and message of each point in {out / 'points'}/")


#: ``cortege sweep`` prints this many of the points that did not end "ok"
FAILED_SHOWN = 10


def _failed_points(spec, out: Path) -> list[str]:
    """One line per point of ``spec`` in ``out/points`` whose status is not "ok": its parameters,
    status and message (the sweep's points/<key>.json)."""
    import json

    from .sweep import point_key, points

    lines = []
    for p in points(spec):
        path = out / "points" / f"{point_key(p)}.json"
        if not path.is_file():
            continue
        res = json.loads(path.read_text(encoding="utf-8")).get("result") or {}
        if res.get("status") != "ok":
            where = ", ".join(f"{k} = {v:g}" for k, v in p.items())
            lines.append(f"{where}: {res.get('status')}: {res.get('message') or '(no message)'}")
    return lines


# --------------------------------------------------------------------------- reproduce
@main.command()
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("reproduction"),
              show_default=True)
@click.option("--only", "only", multiple=True, help="Example id (e.g. 2.1a); repeat for several.")
def reproduce(out: Path, only: tuple[str, ...]) -> None:
    """Run the thesis's examples and write report.md: its numbers beside cortege's."""
    from .reproduce import EXAMPLES
    from .reproduce import reproduce as run_all

    unknown = [i for i in only if i not in EXAMPLES]
    if unknown:
        raise click.BadParameter(f"unknown example {unknown[0]!r}; available: {', '.join(EXAMPLES)}", param_hint="--only")
    t0 = time.perf_counter()
    reports = run_all(out, list(only) or None)
    for rep in reports:
        counts = {v: sum(r.verdict == v for r in rep.rows) for v in ("matched", "differs", "beyond")}
        click.echo(f"{rep.title}: " + ", ".join(f"{n} {v}" for v, n in counts.items()))
        if rep.verdict:
            click.echo(f"  run verdict: {rep.verdict}")
    click.echo(f"wrote {out / 'report.md'} and {out / 'report.html'} in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":  # pragma: no cover
    main()
