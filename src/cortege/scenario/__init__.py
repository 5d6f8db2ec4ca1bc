"""Scenario files (TOML), validated with pydantic; every error names its field.

A scenario says what to design, what to simulate and how to record it.  The schema,
section by section (units SI, angles in radians)::

    name = "example-2.1a"            # required, used in file names
    description = "..."              # optional
    thesis = "Example 2.1(a)"        # optional: the thesis example it states

    [reference]                      # kind = circle | figure_eight | ramp | harmonic | waypoints
    kind = "circle"
    radius = 2.0
    angular_rate = 0.025

    [[robots]]                       # one table per robot; theta/v default to the
    x = 1.9                          # reference's heading and speed at t = 0
    y = 0.1

    [design]                         # theorem = "2.1" | "2.2"
    theorem = "2.2"
    alpha = 0.04
    eta = 0.04
    mu1 = 4.0
    mu2 = 0.3
    gain = [-0.0007, -0.0469]        # optional: certify this K = [k1 I, k2 I] (or a 2x4 K)
                                     # instead of synthesising one

    [simulation]
    dt = 0.05
    t_final = 500.0
    record_interval = 0.5

    [saturation]                     # optional: u_max, a_max, omega_max

    [noise]                          # optional: measurement noise (2.20)/(3.17)
    kind = "uniform"                 # uniform | gaussian | disc
    position = [0.0, 2e-5]           # interval of δ_px and δ_py [m]
    velocity = [0.0, 1e-3]           # interval of δ_vx and δ_vy [m/s]

With ``[design] theorem = "2.3"`` (``[followers] theorem = "3.3"``, Remark 3.3) the gain
minimises the steady-state bound for that noise; see docs/scenarios.md.

Unknown keys are rejected with the closest valid key suggested; :func:`load_scenario`
raises :class:`~cortege.errors.ScenarioError` with ``file: section.field: problem``.

The package, module by module: :mod:`.numbers` (how every number is validated),
:mod:`.sections` ([reference], [[robots]], [simulation], [saturation], [noise], [delay]),
:mod:`.design` ([design], [followers]), :mod:`.platoon` ([formation], [string_stability]),
:mod:`.root` (:class:`Scenario`, the checks across sections and the built objects) and
:mod:`.messages` (pydantic's errors as one line each).
"""

from __future__ import annotations

import errno
import tomllib
from importlib import resources
from pathlib import Path

from pydantic import ValidationError

from ..errors import ScenarioError
from .design import DesignSpec, FollowersSpec, SpacingSpec, _DesignCommon  # noqa: F401  (private bases: see below)
from .messages import format_validation_error
from .numbers import (
    MAX_RECORDED_VALUES,
    MAX_STEPS,
    Finite,
    Integer,
    Number,
    Pair,
    Positive,
    _no_text,  # noqa: F401  (the validator every numeric field carries; tests check that)
)
from .platoon import FormationSpec, ShapeSpec, StringStabilitySpec
from .root import Scenario
from .sections import (
    CircleRef,
    ConstantDelaySpec,
    DelaySection,
    DiscNoiseSpec,
    FigureEightRef,
    GaussianNoiseSpec,
    HarmonicRef,
    NoiseSection,
    RampRef,
    RandomDelaySpec,
    ReferenceSpec,
    RobotSpec,
    SaturationSpec,
    SawtoothDelaySpec,
    SimulationSpec,
    SinusoidalDelaySpec,
    UniformNoiseSpec,
    WaypointsRef,
    _DelayCommon,  # noqa: F401
)

# Every model is re-exported here, the private bases too (tests/test_scenario.py walks this
# namespace to check that every numeric field refuses text); __all__ names the public API.
__all__ = [
    "MAX_RECORDED_VALUES", "MAX_STEPS", "Finite", "Integer", "Number", "Pair", "Positive",
    "CircleRef", "FigureEightRef", "RampRef", "HarmonicRef", "WaypointsRef", "ReferenceSpec",
    "RobotSpec", "SimulationSpec", "SaturationSpec",
    "UniformNoiseSpec", "GaussianNoiseSpec", "DiscNoiseSpec", "NoiseSection",
    "ConstantDelaySpec", "SinusoidalDelaySpec", "SawtoothDelaySpec", "RandomDelaySpec", "DelaySection",
    "DesignSpec", "FollowersSpec", "SpacingSpec", "ShapeSpec", "FormationSpec", "StringStabilitySpec",
    "Scenario", "parse_scenario", "load_scenario", "shipped_path", "shipped_scenarios",
]


def parse_scenario(data: dict, source: str = "scenario") -> Scenario:
    """Validate a scenario given as a dict (e.g. parsed TOML)."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(exc, data, source)) from None


def shipped_path(name: str) -> Path:
    """Path of a scenario shipped with cortege (``cortege/scenarios/NAME.toml``)."""
    return Path(str(resources.files("cortege") / "scenarios" / f"{name}.toml"))


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped with cortege."""
    folder = Path(str(resources.files("cortege") / "scenarios"))
    return sorted(p.stem for p in folder.glob("*.toml"))


def _is_file(path: Path) -> bool:
    """``path.is_file()``, False where the name cannot be a file (longer than the file system
    allows: a one-line TOML text)."""
    try:
        return path.is_file()
    except OSError:
        return False


def load_scenario(source) -> Scenario:
    """A validated :class:`Scenario` from any of the forms a user has at hand.

    source : a path to a TOML file (``str`` or ``Path``); the name of a shipped scenario
             (``"example-2.1a"``, see :func:`shipped_scenarios`); a TOML text (a string with a
             newline); the dict a TOML file parses to; or a ``Scenario`` (returned as it is).
    Raises :class:`~cortege.errors.ScenarioError` naming the file (or "scenario") and the field.
    """
    if isinstance(source, Scenario):
        return source
    if isinstance(source, dict):
        return parse_scenario(source)
    if isinstance(source, str) and "\n" in source:
        try:
            data = tomllib.loads(source)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"scenario text: not valid TOML: {exc}") from None
        return parse_scenario(data, "scenario text")
    if not isinstance(source, (str, Path)):
        raise ScenarioError(f"a scenario is a file path, a shipped scenario's name, a TOML text, a dict or a "
                            f"Scenario; got {type(source).__name__}")
    if isinstance(source, str) and not source.strip():
        raise ScenarioError("the scenario is an empty string; give a file path, a shipped scenario's name "
                            f"({', '.join(shipped_scenarios())}) or a TOML text")
    path = Path(source)
    bare = isinstance(source, str) and "/" not in source and "\\" not in source
    shipped = shipped_path(source.removesuffix(".toml")) if bare else None
    if not _is_file(path) and shipped is not None and _is_file(shipped):  # a folder of that name (a run's out) is not it
        path = shipped
    try:
        text = path.read_text(encoding="utf-8")
    except (FileNotFoundError, OSError) as missing:
        if not isinstance(missing, FileNotFoundError) and getattr(missing, "errno", None) != errno.ENAMETOOLONG:
            raise ScenarioError(f"{path}: cannot read the scenario file ({missing.__class__.__name__})") from None
        if isinstance(source, str) and "=" in source:  # meant as a one-line TOML text, not a file name
            try:
                data = tomllib.loads(source)
            except tomllib.TOMLDecodeError as exc:
                raise ScenarioError(f"{source[:80]}: no such scenario file; read as a TOML text it is not valid "
                                    f"TOML: {exc}") from None
            return parse_scenario(data, "scenario text")
        hint = ""
        if bare:
            hint = f" (nor a shipped scenario: {', '.join(shipped_scenarios())})"
        raise ScenarioError(f"{path}: no such scenario file{hint}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: cannot read the scenario file ({exc.__class__.__name__})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return parse_scenario(data, str(path))
