"""``[followers] robust_gain = { kind = "adaptive", ... }``: the adaptive robust gain in a scenario
(cortege.control.AdaptiveGain), its parsing and the errors that name the field and the fix."""

from __future__ import annotations

import pytest

from cortege.control import AdaptiveGain
from cortege.errors import ScenarioError
from cortege.scenario import load_scenario, shipped_path

#: the rho_rule line of example-3.1's [followers]; robust_gain (and extra keys) go after it
ANCHOR = 'rho_rule = "thesis"           # ρ2 = max‖a_r‖ + η1 (Assumption 3.2 along the chain)\n'


def _text(robust_gain: str | None, extra: str = "") -> str:
    text = shipped_path("example-3.1").read_text(encoding="utf-8")
    assert text.count(ANCHOR) == 1
    gain = "" if robust_gain is None else f"robust_gain = {robust_gain}\n"
    return text.replace(ANCHOR, ANCHOR + gain + extra)


def test_the_shipped_platoon_has_no_adaptive_gain():
    assert load_scenario(_text(None)).followers.robust_gain is None


def test_robust_gain_parses_and_builds_the_adaptive_gain():
    sc = load_scenario(_text('{ kind = "adaptive", law = "sigma", rate = 2.0, sigma = 0.1, initial = 0.01, '
                             'theta_max = 1.5 }'))
    spec = sc.followers.robust_gain
    assert spec.kind == "adaptive"
    assert spec.build() == AdaptiveGain("sigma", rate=2.0, sigma=0.1, initial=0.01, theta_max=1.5)
    assert spec.build().bound(sup_w=0.05) == pytest.approx(0.5)  # max(0.01, 0.05/0.1)
    # the defaults: γₐ = 1, Θ̂(0) = 0, no projection
    thesis = load_scenario(_text('{ kind = "adaptive", law = "thesis" }')).followers.robust_gain.build()
    assert thesis == AdaptiveGain("thesis", rate=1.0, sigma=None, initial=0.0, theta_max=None)
    # the same section as a dict
    data = load_scenario(_text(None)).model_dump(exclude_none=True)
    data["followers"]["robust_gain"] = {"kind": "adaptive", "law": "thesis", "rate": 0.5}
    assert load_scenario(data).followers.robust_gain.build().rate == 0.5


@pytest.mark.parametrize("gain, extra, message", [
    ('{ kind = "adaptive", law = "sigma" }', "",
     r"followers\.robust_gain: adaptive law 'sigma' needs `sigma` > 0 .*e\.g\. sigma = 0\.1; or use law 'thesis'"),
    ('{ kind = "adaptive", law = "thesis", sigma = 0.1 }', "",
     r"followers\.robust_gain: adaptive law 'thesis' .* takes no `sigma`; remove sigma or use law 'sigma'"),
    ('{ kind = "adaptive", law = "thesis" }', "robust_term = false\n",
     r"followers: robust_gain is the robust term's adaptive gain and robust_term = false removes the term; "
     r"remove followers\.robust_gain or set robust_term = true"),
    # cacc, headway: refused as not constant spacing, whatever robust_term says
    ('{ kind = "adaptive", law = "thesis" }', 'robust_term = false\nspacing = { policy = "cacc", headway = 0.5 }\n',
     r"followers: robust_gain .* needs constant spacing; with spacing policy 'cacc' remove followers\.robust_gain"),
    ('{ kind = "adaptive", law = "thesis" }', 'spacing = { policy = "cacc", headway = 0.5 }\n',
     r"with spacing policy 'cacc' remove followers\.robust_gain"),
    ('{ kind = "adaptive", law = "thesis" }', 'robust_term = false\nspacing = { policy = "headway", headway = 0.5 }\n',
     r"with spacing policy 'headway' remove followers\.robust_gain \(or use spacing policy 'constant'\)"),
    ('{ kind = "adaptive", law = "tesis" }', "", r"followers\.robust_gain\.law: Input should be 'thesis' or 'sigma'"),
    ('{ kind = "fixed", law = "thesis" }', "", r"followers\.robust_gain\.kind: Input should be 'adaptive'"),
    ('{ law = "thesis" }', "", r"followers\.robust_gain\.kind: required field is missing"),
    ('{ kind = "adaptive", law = "sigma", sigam = 0.1 }', "",
     r"followers\.robust_gain\.sigam: unknown key 'sigam'; did you mean 'sigma'\?"),
    ('{ kind = "adaptive", law = "thesis", rate = 0 }', "",
     r"followers\.robust_gain\.rate: Input should be greater than 0"),
    ('{ kind = "adaptive", law = "thesis", rate = "1" }', "",
     r"followers\.robust_gain\.rate: must be a number, not a string \('1'\); remove the quotes"),
    ('{ kind = "adaptive", law = "thesis", initial = -1 }', "",
     r"followers\.robust_gain\.initial: Input should be greater than or equal to 0"),
    ('{ kind = "adaptive", law = "thesis", initial = 2.0, theta_max = 1.0 }', "",
     r"followers\.robust_gain: adaptive `initial` = 2 is above `theta_max` = 1.*lower initial or raise theta_max"),
])
def test_bad_robust_gain_names_the_field_and_the_fix(gain, extra, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(_text(gain, extra))
