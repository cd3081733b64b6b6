"""Proof of the discrepancy workflow on generated campaigns: each holds an effect that the
starting model lacks (or none), with camera-like sampling (60 frames/s), 0.1-0.3 mm noise and
20-s records; the workflow sees only the records."""

import json

import numpy as np
import pytest

import feh_jax as fj

U3 = (0.55, 0.59, 0.63)
# At most two effects are expected in any case here; a narrower free block is cheaper.
FAST = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=2)


@pytest.fixture(scope="module")
def vi_only(model):
    return model.without_effect("fluid_beam_velocity").without_effect("fluid_beam_position")


def run(start, truth, table, U=U3, noise=2e-4, seed=1):
    camp = fj.synthetic_campaign(truth, table, U, T=20.0, fs=60.0, noise=noise, seed=seed)
    d = fj.diagnose(start, camp, table, settings=FAST, progress=False)
    print(d.verdict)  # the numbers, shown with -s
    return d


def closed(d):
    """The gap shrank, down to the data's own scatter (chi^2 per residual of order 1)."""
    return d.gap_final["chi2"] < d.gap_initial["chi2"] and d.gap_final["chi2_per_residual"] < 3


def within(step, key, true, n_sigma=4.0):
    """The refitted coefficient agrees with the truth within its reported uncertainty."""
    v, s = step["coefficients_final"][key], step["uncertainty_final"][key]
    # 2 % allows for the fixed-step simulation of the diagnosis against adaptive data.
    return abs(v - true) < max(n_sigma * s, 0.02 * abs(true)) and s < 0.25 * abs(true)


def test_paper_case_names_the_fluid_beam_terms(model, table, vi_only):
    """Data from the paper's model, start from the VI-only base (the 'commonly employed
    approach'): the workflow finds both direct fluid-beam terms, and reports that
    structural damping is the same term as fluid_beam_velocity."""
    d = run(vi_only, model, table)
    assert set(d.named_effects) == {"fluid_beam_velocity", "fluid_beam_position"}
    fbv = next(s for s in d.steps if s["effect"] == "fluid_beam_velocity")
    assert "structural_damping" in fbv["indistinguishable_from"]
    # The same term: no tip record at any speed separates them.
    assert (
        fbv["discriminating_measurement"]["partners"]["structural_damping"]["separation_sigma"] < 3
    )
    assert closed(d)
    assert d.gap_final["max_abs_frequency_error"] < 1e-3
    assert d.steps[-1]["coefficients_final"]
    fbp = next(s for s in d.steps if s["effect"] == "fluid_beam_position")
    assert within(fbv, "gamma", 0.0626) and within(fbp, "beta", 3.11)
    assert d.adequacy["explained"], d.adequacy


@pytest.mark.parametrize(
    "effect,coef,noise",
    [("fluid_beam_position", {"beta": 2.0}, 2e-4), ("added_mass", {"m_a": 3e-3}, 1e-4)],
)
def test_added_mass_against_fluid_beam_position(table, vi_only, effect, coef, noise):
    """Both lower the frequency; only the trend with U tells them apart (three speeds)."""
    truth = vi_only.with_effect(fj.make_effect(effect, coef))
    d = run(vi_only, truth, table, U=(0.45, 0.55, 0.63), noise=noise)
    assert d.named_effects[0] == effect
    other = {"fluid_beam_position": "added_mass", "added_mass": "fluid_beam_position"}[effect]
    assert other not in d.steps[0]["indistinguishable_from"]
    assert other not in d.named_effects
    ((k, v),) = coef.items()
    assert within(d.steps[0], k, v)
    assert closed(d)
    assert d.adequacy["explained"], d.adequacy


@pytest.mark.parametrize("k3,noise,seed", [(1.5e6, 3e-4, 2)])
def test_cubic_stiffness(model, table, k3, noise, seed):
    """Cubic stiffness shifts the frequency with amplitude, and so with U. At the larger noise
    quadratic damping explains nearly as much; then the tie must be reported, with the speed
    that would separate the two."""
    d = run(model, model.with_effect(fj.CubicStiffness(k3=k3)), table, noise=noise, seed=seed)
    assert d.named_effects == ["cubic_stiffness"]
    step = d.steps[0]
    assert abs(step["coefficients_final"]["k3"] / k3 - 1) < 0.1
    assert d.gap_final["chi2"] < d.gap_initial["chi2"] / 5
    for other in step["indistinguishable_from"]:
        assert other == "quadratic_damping"
        assert step["discriminating_measurement"]["separation_sigma"] > 3
    # h2 entered chi2 at 8 sigma (chi2 101 on 12 dof) while the records do not carry it: its
    # sigma came from the scatter of 3 windows, a fifteenth of what the noise alone gives.
    assert d.adequacy["explained"], d.adequacy


def test_lift_offset(model, table):
    d = run(model, model.with_effect(fj.LiftOffset(F_0=2e-3)), table, seed=4)
    assert d.named_effects == ["lift_offset"]
    assert within(d.steps[0], "F_0", 2e-3)
    assert d.disagreement["largest"] in ("offset", "h2")
    assert closed(d)
    assert d.adequacy["explained"], d.adequacy


def test_vortex_shedding_starts_St_from_the_line(model, table):
    """The extra lines (the shedding line St U / D and its combination tones with the limit
    cycle) start St and F_v; the effect is named alone, significantly, St within 1 %, and the
    data are explained. The basin of St is narrow (at St 0.2 % off, the frequency of the record
    at 0.63 m/s is 27 sigma off, at 1.5 % off 500 sigma, with local minima between): from the
    FFT bins of the lines, St started 0.2 % off and stopped at 0.2954 (chi2 316 on 16 dof),
    with a spurious cubic stiffness named second."""
    d = run(model, model.with_effect(fj.VortexShedding(F_v=1e-2, St=0.3)), table, seed=5)
    assert d.named_effects == ["vortex_shedding"]
    assert d.disagreement["records_with_extra_lines"] >= 2
    # A start from the lines, reading them as the shedding line or its combination tones.
    assert any(abs(x["St"] / 0.3 - 1) < 0.01 for x in d.starts["vortex_shedding"])
    step = d.steps[0]
    assert abs(step["coefficients_final"]["St"] / 0.3 - 1) < 0.01
    # Significant by the workflow's own criterion (the BIC drop), and the gap shrinks.
    assert step["score"] > FAST.threshold
    assert step["loss_after"] < step["loss_before"]
    assert d.adequacy["explained"], d.adequacy


def test_null_case_names_nothing(model, table, tmp_path):
    d = run(model, model, table, seed=6)
    assert d.named_effects == []
    assert "adequate" in d.verdict
    assert d.adequacy["explained"] and "does not explain" not in d.verdict
    assert d.gap_final["chi2_per_residual"] < 3
    d.save(tmp_path / "diagnosis.json")
    back = json.loads((tmp_path / "diagnosis.json").read_text())
    for key in ("steps", "named_effects", "gap_initial", "gap_final", "verdict", "adequacy"):
        assert key in back


def test_two_effects(model, table):
    """At k3 = 2e6 the choice between cubic stiffness and quadratic damping flipped with the
    solver step (README, limits); at 3e6 the cubic term is clear."""
    truth = model.with_effect(fj.CubicStiffness(k3=3e6)).with_effect(fj.LiftOffset(F_0=2e-3))
    d = run(model, truth, table, seed=7)
    assert set(d.named_effects) == {"cubic_stiffness", "lift_offset"}
    for s in d.steps:
        assert s["loss_after"] < s["loss_before"]
        assert all(np.isfinite(v) and v > 0 for v in s["uncertainty_final"].values())
    assert closed(d)
    assert d.adequacy["explained"], d.adequacy


def test_bad_input(model, table):
    camp = fj.synthetic_campaign(model, table, (0.63,), T=8.0, fs=60.0, seed=0)
    with pytest.raises(ValueError, match="fewer than two windows"):
        fj.diagnose(model, camp, table, settings=FAST, progress=False)
    with pytest.raises(ValueError, match="unknown candidate"):
        fj.diagnose(model, camp, table, candidates=["magic"], progress=False)
    with pytest.raises(ValueError, match="already in the model"):
        fj.diagnose(model, camp, table, candidates=["fluid_beam_position"], progress=False)
    with pytest.raises(ValueError, match="unknown features"):
        fj.diagnose(
            model, camp, table, settings=fj.DiagnoseSettings(features=("x",)), progress=False
        )
    with pytest.raises(ValueError, match="cannot calibrate"):
        fj.diagnose(model, camp, table, free=["nu"], progress=False)
