"""An open model: a user's effect, written in a test script as a subclass of
`fj.AbstractEffect` with no metadata, is simulated, swept, calibrated and named by
`diagnose` as a candidate when it is the hidden truth."""

import math

import numpy as np
import pytest

import feh_jax as fj


class TipSpring(fj.AbstractEffect):
    """A linear spring at the tip (N/m): a support the library does not know."""

    name = "tip_spring"
    coefficients = ("k_t",)
    k_t: float = 0.0

    def force(self, ctx):
        return -self.k_t * ctx.w_tip * ctx.modal.z_tip


def test_metadata_lives_on_the_classes(model):
    """One vocabulary: paths, and the metadata of each parameter from its owner class."""
    assert model.resolve("gamma") == "effects.fluid_beam_velocity.gamma"
    assert model.resolve("m") == "vi.m"
    assert model.info("vi.m").transform == "log" and model.info("vi.m").sign == 1
    assert model.info("effects.fluid_beam_position.beta").transform == "softening"
    assert fj.QuadraticDamping.info("c_q").sign == 1
    assert not fj.QuadraticDamping.info("c_q").admissible(-1.0)
    assert fj.CubicStiffness.signature.startswith("frequency")
    with pytest.raises(ValueError, match="lacks"):
        model.resolve("k3")
    # A user's class without metadata gets the defaults: signed, either sign, no bounds.
    c = TipSpring.info("k_t")
    assert (c.transform, c.sign, c.bounds) == ("signed", 0, (-math.inf, math.inf))
    assert c.typical(0.0) == 1.0 and c.typical(-0.2) == 0.2
    # params.json knows the user's effect once its class exists.
    m = model.with_effect(TipSpring(k_t=0.3))
    back = fj.model_from_dict(fj.model_to_dict(m))
    assert float(back.get("effects.tip_spring.k_t")) == 0.3


def test_user_effect_simulates_and_sweeps(model, table):
    """The spring raises the linear frequency as sqrt(1 + k_t z1^2 / (zeta w^2)) would: the
    limit cycle's frequency rises, and a sweep over k_t by its bare name sees the same."""
    m = model.with_effect(TipSpring(k_t=0.3))
    f0 = fj.oscillation(fj.simulate(model, 0.6, table, t1=20.0, fs=50.0, w0=8e-3))
    f1 = fj.oscillation(fj.simulate(m, 0.6, table, t1=20.0, fs=50.0, w0=8e-3))
    assert f1["frequency_Hz"] > f0["frequency_Hz"] * 1.01
    sw = fj.sweep(m, 0.6, table, k_t=[0.0, 0.3], t1=20.0, critical=False)
    assert sw.frequency_Hz[1] == pytest.approx(f1["frequency_Hz"], rel=2e-3)
    assert sw.frequency_Hz[0] == pytest.approx(f0["frequency_Hz"], rel=2e-3)


def test_user_effect_calibrates(model, table):
    """Noise-free data; the 1e-4 floor of the frequency (a 10-s simulated window against
    the record) allows an error of about 1 % in k_t at this size of the effect."""
    truth = model.with_effect(TipSpring(k_t=1.0))
    camp = fj.synthetic_campaign(truth, table, (0.6,), T=20.0, fs=60.0, noise=0.0, seed=0)
    res = fj.calibrate(
        model.with_effect(TipSpring(k_t=0.5)), camp, free=["k_t"], table=table, progress=False
    )
    print(res.parameters, res.records, res.message)
    assert res.parameters["k_t"] == pytest.approx(1.0, rel=0.02)
    assert np.isfinite(res.uncertainty["k_t"])


def test_user_effect_named_by_diagnose(model, table):
    """The hidden truth is the user's effect; with it among the library's candidates,
    diagnose names it and recovers its coefficient (its instance value is the start)."""
    truth = model.with_effect(TipSpring(k_t=1.0))
    # Speeds far apart: beta (free, U^2) and the spring (U-independent) both stiffen.
    camp = fj.synthetic_campaign(truth, table, (0.45, 0.63), T=16.0, fs=60.0, noise=2e-4, seed=3)
    settings = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=1)
    d = fj.diagnose(
        model,
        camp,
        table,
        candidates=["added_mass", TipSpring(k_t=0.5)],
        settings=settings,
        progress=False,
    )
    print(d.verdict)
    assert d.named_effects == ["tip_spring"]
    step = d.steps[0]
    assert step["evidence"]["signature"] == TipSpring.signature
    v, s = step["coefficients_final"]["k_t"], step["uncertainty_final"]["k_t"]
    print(v, s, step["coefficients"], d.gap_final["chi2"], d.candidates)
    assert abs(v - 1.0) < max(4 * s, 0.02) and s < 0.25
    assert fj.Diagnosis(**{**d.to_dict(), "spectra": {}}).model.get("effects.tip_spring.k_t") == v


def test_candidate_types(model, table):
    camp = fj.synthetic_campaign(model, table, (0.63,), T=16.0, fs=60.0, seed=0)
    with pytest.raises(TypeError, match="candidate"):
        fj.diagnose(model, camp, table, candidates=[3.0], progress=False)
    with pytest.raises(TypeError, match="Harvester"):
        fj.diagnose("model", camp, table, progress=False)
    with pytest.raises(TypeError, match="Campaign"):
        fj.calibrate(model, [camp], progress=False)
    with pytest.raises(TypeError, match="ForceTable"):
        fj.calibrate(model, camp, ("gamma",), progress=False)  # the old positional `free`
