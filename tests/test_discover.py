"""Discovery beyond the library (issue 21): a user's candidates compose with the library's,
and a frequency coefficient starts from the residual spectral lines; reduced proofs of the
discovery stage on generated campaigns (three speeds, 20-s records)."""

import importlib.util
import json
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax.cli import main

U3 = (0.55, 0.59, 0.63)
U5 = (0.55, 0.57, 0.59, 0.61, 0.63)
FAST = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=2)


class Shake(fj.AbstractEffect):
    """A user's fixed-frequency tip force F_s sin(2 pi f_s t) (N, Hz): a pump's vibration."""

    name: ClassVar[str] = "test_shake"
    coefficients: ClassVar[tuple] = ("F_s", "f_s")
    meta: ClassVar[dict] = {
        "F_s": fj.Coefficient(scale=1e-3, unit="N"),
        "f_s": fj.Coefficient(transform="log", sign=1, positive=True, unit="Hz", lines="Hz"),
    }
    F_s: float = eqx.field(converter=float, default=0.0)
    f_s: float = eqx.field(converter=float, default=5.0)

    def force(self, ctx):
        return self.F_s * jnp.sin(2 * jnp.pi * self.f_s * ctx.t) * ctx.modal.z_tip


class Friction(fj.AbstractEffect):
    """Dry friction at the tip, -F_c tanh(dw / v_s) (N, m/s): a clamp that rubs."""

    name: ClassVar[str] = "test_friction"
    coefficients: ClassVar[tuple] = ("F_c", "v_s")
    F_c: float = eqx.field(converter=float, default=0.0)
    v_s: float = eqx.field(converter=float, default=3e-3)

    def force(self, ctx):
        return -self.F_c * jnp.tanh(ctx.dw_tip / self.v_s) * ctx.modal.z_tip


def test_coefficient_lines_is_checked():
    with pytest.raises(ValueError, match="lines must be one of"):
        fj.Coefficient(lines="rad/s")
    assert fj.VortexShedding.info("St").lines == "strouhal"


def test_user_candidate_composes_and_its_frequency_starts_from_the_line(model, table):
    """`[*fj.CANDIDATES, MyEffect(...)]` on the default model: the candidates it carries are
    skipped and listed; the user's shake, started 2 % off (4.9 Hz for 5.0 Hz), starts from
    the line instead, is named alone, and its frequency is recovered within 0.5 %."""
    truth = model.with_effect(Shake(F_s=4e-3, f_s=5.0))
    camp = fj.synthetic_campaign(truth, table, U3, T=20.0, fs=60.0, noise=2e-4, seed=3)
    cands = [*fj.CANDIDATES, Shake(f_s=4.9)]
    d = fj.diagnose(model, camp, table, candidates=cands, settings=FAST, progress=False)
    print(d.verdict)
    assert set(d.skipped) == {"fluid_beam_velocity", "fluid_beam_position"}
    assert any(abs(s["effects.test_shake.f_s"] / 5.0 - 1) < 0.005 for s in d.starts["test_shake"])
    assert d.named_effects == ["test_shake"]
    c = d.steps[0]["coefficients_final"]
    assert abs(c["f_s"] / 5.0 - 1) < 0.005
    assert abs(abs(c["F_s"]) / 4e-3 - 1) < 0.2
    assert d.adequacy["explained"], d.adequacy
    with pytest.raises(ValueError, match="no candidate left"):
        fj.diagnose(model, camp, table, candidates=["fluid_beam_velocity"], progress=False)


def _cli_diagnose(camp, tmp_path, flag):
    """`feh-jax diagnose` of `camp` in the reduced setting (6-s windows, lift_offset the
    only candidate) with `flag`; **returns** (diagnosis.json, the output folder)."""
    manifest = fj.save_campaign(camp, tmp_path / "camp")
    out = tmp_path / "diag"
    args = ["diagnose", str(manifest), "--out", str(out), "--window", "6", "--transient", "2"]
    args += ["--max-effects", "2", "--candidates", "lift_offset", flag]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    return json.loads((out / "diagnosis.json").read_text()), out


def test_discovered_force_r2_fits_the_phase_per_record(model, table):
    """`fj.discovered_force_r2` along the true trajectories (one speed, 8-s records): the
    hidden shake found with another time origin and sign scores 1 (the shift is a
    nuisance), nothing scores 0, a 1 % frequency error over the record loses phase."""
    truth = model.with_effect(Shake(F_s=4e-3, f_s=5.0))
    hidden = "4e-3 * sin(2 * pi * 5.0 * t)"
    kw = {"T": 8.0, "transient": 2.0}
    fit = fj.discovered_force_r2(truth, table, [0.6], hidden, "-4e-3 * sin(10 * pi * t + 1)",
                                 period=0.2, **kw)  # fmt: skip
    assert fit["r2"] > 1 - 1e-6 and len(fit["shift_s"]) == 1, fit
    assert abs(fj.discovered_force_r2(truth, table, [0.6], hidden, "0 * t", **kw)["r2"]) < 1e-3
    off = fj.discovered_force_r2(truth, table, [0.6], hidden, "4e-3 * sin(2 * pi * 5.05 * t)",
                                 period=1 / 5.05, **kw)  # fmt: skip
    # A sinusoid whose phase drifts by +-phi over the record: R^2 = 2 sinc(phi) - 1.
    phi = 2 * np.pi * 0.05 * 4.0
    assert abs(off["r2"] - (2 * np.sin(phi) / phi - 1)) < 0.02, off
    lin = fj.discovered_force_r2(truth, table, [0.6], lambda w, dw, U, t: -1e-3 * dw,
                                 "-1e-3 * dw", **kw)  # fmt: skip
    assert lin["r2"] > 1 - 1e-9 and lin["shift_s"] == [0.0]


def test_discovers_a_fixed_frequency_shake(model, table, tmp_path):
    """A pump's shake, 4 mN at 5 Hz, that no candidate explains (reduced: the candidates
    the shake would be mistaken for are cut to lift_offset, three speeds, 20-s records),
    through `feh-jax diagnose --discover`: the learned force closes the gap, the sparse
    regression proposes a line term, and the refitted term is kept, the data explained,
    with its frequency within 1 % (measured from the records' lines, the truth within 3 of
    its sigma) and its amplitude within 20 %; diagnosis.json,
    discovered_effects.py, params.json and the figure hold it."""
    truth = model.with_effect(Shake(F_s=4e-3, f_s=5.0))
    camp = fj.synthetic_campaign(truth, table, U3, T=20.0, fs=60.0, noise=2e-4, seed=3)
    d, out = _cli_diagnose(camp, tmp_path, "--discover")
    print(d["verdict"])
    # The final model is the start plus the discovered term; the library's picks apart.
    assert d["named_effects"] == [] and isinstance(d["discovery"]["library_named"], list)
    assert d["discovery"]["library_adequacy"]["status"] == "not explained"
    assert len(d["discovered"]) == 1, d["discovery"]
    (term,) = d["discovered"]
    c = term["coefficients"]
    assert abs(c["f"] / 5.0 - 1) < 0.01 and abs(abs(c["A"]) / 4e-3 - 1) < 0.2
    assert term["delta_chi2"] > 100 and set(term["sigma"]) == {"A", "f"}
    # The frequency is measured from the records' lines (over each whole record), its sigma
    # the spread of that measurement: the truth within 3 of it.
    assert term["measured"] == ["f"] and abs(c["f"] - 5.0) < 3 * term["sigma"]["f"], term
    # The force's sigma holds the step's error (the fit redone at half the step).
    assert term["sigma_numerical"]["f"] == 0.0 and term["sigma_numerical"]["A"] > 0
    assert abs(abs(c["A"]) - 4e-3) < 3 * term["sigma"]["A"], term
    assert d["adequacy"]["explained"], d["adequacy"]
    # The discovered force along the true trajectories: every record, whole, its phase a
    # nuisance (a record's time origin is arbitrary).
    fit = fj.discovered_force_r2(truth, table, U3, "4e-3 * sin(2 * pi * 5.0 * t)",
                                 term["expression"], T=20.0, period=1 / c["f"])  # fmt: skip
    print("R^2 along the true trajectories", fit)
    assert fit["r2"] >= 0.9, fit
    # The expression is NumPy in t; the file's class is importable and in params.json.
    t0 = np.linspace(0, 1, 5)
    ns = {k: getattr(np, k) for k in ("sin", "cos", "tanh", "exp", "abs", "sign", "sqrt", "pi")}
    vals = eval(term["expression"], ns | {"t": t0, "w": 0 * t0, "dw": 0 * t0, "U": 0.6})  # noqa: S307
    assert np.allclose(vals, c["A"] * np.sin(2 * np.pi * c["f"] * t0))
    assert term["effect"] in json.loads((out / "params.json").read_text())["effects"]
    spec = importlib.util.spec_from_file_location("disc", out / "discovered_effects.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert issubclass(getattr(mod, "Discovered" + term["effect"].split("_")[1]), fj.AbstractEffect)
    assert (out / "discovery.png").stat().st_size > 0


ALWAYS = fj.DiscoverSettings(always=True)  # the stage runs on explained records too


def _nothing_learned(d):
    """The stage ran from the library's final model and learned nothing: the network took
    no step (chi^2 at most its expected value nu) or lowered chi^2 by less than one term's
    price, far less than nu (more would be the noise fitted); nothing proposed, the
    library's model kept and explained, and diagnosis.json `d`'s `discovery` says so."""
    disc = d["discovery"]
    ln = disc["learned"]
    print(disc["status"], {k: v for k, v in ln.items() if k != "adequacy"})
    assert disc["base"] == "library's final model"
    assert disc["status"].startswith("nothing learned"), disc["status"]
    assert ln["chi2_base"] - ln["chi2"] < ln["chi2_target"]
    assert ln["steps"] > 0 or ln["force_rms_N"] == 0.0
    assert disc["proposed"] == [] and d["discovered"] == []
    assert d["adequacy"]["explained"] and d["adequacy"] == disc["library_adequacy"]
    assert "nothing learned" in d["verdict"]


def test_null_case_discovers_nothing(model, table, tmp_path):
    """The default model's own records (reduced: three speeds, 20-s records), the stage
    forced on them (`feh-jax diagnose --discover-always`): nothing learned, the model
    kept, explained."""
    camp = fj.synthetic_campaign(model, table, U3, T=20.0, fs=60.0, noise=2e-4, seed=6)
    d, _ = _cli_diagnose(camp, tmp_path, "--discover-always")
    assert d["named_effects"] == []
    _nothing_learned(d)


def test_in_library_case_discovers_nothing(model, table, tmp_path):
    """Cubic stiffness, in the library (reduced: two candidates): named, explained, and
    the discovery, forced on the library's final model (`always`), adds nothing."""
    truth = model.with_effect(fj.CubicStiffness(k3=1.5e6))
    camp = fj.synthetic_campaign(truth, table, U3, T=20.0, fs=60.0, noise=3e-4, seed=2)
    d = fj.diagnose(model, camp, table, candidates=["cubic_stiffness", "lift_offset"],
                    settings=FAST, progress=False, discover=ALWAYS)  # fmt: skip
    assert d.named_effects == ["cubic_stiffness"]
    d.save(tmp_path / "diagnosis.json")
    _nothing_learned(json.loads((tmp_path / "diagnosis.json").read_text()))


def test_discovers_dry_friction_in_its_form(model, table):
    """Dry friction, -2 mN tanh(dw / 3 mm/s), that no candidate explains, on five speeds
    and 45-s records (`benchmarks/discover.py friction5`, lift_offset the only candidate:
    on three 20-s records the records cannot tell the tanh from c |dw| dw, and the stage
    says so, `indistinguishable`): along the limit cycles the learned force's sparse
    regression proposes terms nearly collinear with the friction there; their refit leaves
    the records unexplained, and the rival refitted alone through the ODE
    (`feh_jax._discovery.rivals`) is the tanh, kept, the data explained, its force within
    2 sigma (the step's error in it). The discovered force along the TRUE trajectory of
    each whole record matches the hidden one with R^2 >= 0.9."""
    F_c, v_s = 2e-3, 3e-3
    truth = model.with_effect(Friction(F_c=F_c, v_s=v_s))
    camp = fj.synthetic_campaign(truth, table, U5, T=45.0, fs=60.0, noise=2e-4, seed=22)
    d = fj.diagnose(model, camp, table, candidates=["lift_offset"], progress=False,
                    discover=True, log=print)  # fmt: skip
    print(d.verdict)
    assert d.discovery["library_adequacy"]["status"] == "not explained"
    assert len(d.discovered) == 1, d.discovery
    (term,) = d.discovered
    assert "tanh" in term["expression"] or "sign" in term["expression"], term
    assert term["indistinguishable"] == [], term
    assert d.adequacy["explained"], d.adequacy
    # Along the TRUE trajectory of each whole record (10 s of transient cut, as generated).
    fit = fj.discovered_force_r2(truth, table, U5, lambda w, dw, U, t: -F_c * np.tanh(dw / v_s),
                                 term["expression"], T=45.0)  # fmt: skip
    print("R^2 per record", fit["r2_per_record"])
    assert min(fit["r2_per_record"]) >= 0.9, fit
    c, sig = term["coefficients"], term["sigma"]
    print("coefficients", c, "sigma", sig, "numerical", term["sigma_numerical"])
    assert abs(abs(c["F_c"]) - F_c) < 2 * sig["F_c"] and abs(c["v_s"] - v_s) < 2 * sig["v_s"]
    # The figure's closed form is the kept term, not the sparse regression's.
    smp = d.discovery_samples
    assert np.allclose(smp["closed"], c["F_c"] * np.tanh(np.asarray(smp["dw"]) / c["v_s"]))
    assert "regression" in smp and not np.allclose(smp["regression"], smp["closed"])


def test_rivals_are_one_per_family():
    """Along limit cycles at three speeds, a dry-friction force: the viscous family (dw,
    U*dw, U**2*dw, one shape per record) takes one rival's place, not three, so the tanh
    (the hidden form) is among the four."""
    from feh_jax._discovery.rivals import rivals

    t = np.linspace(0, 4, 2000)
    U = np.repeat([0.55, 0.59, 0.63], t.size)
    rec = np.repeat([0, 1, 2], t.size)
    A = np.repeat([3e-3, 5e-3, 8e-3], t.size)
    tt = np.tile(t, 3)
    w = A * np.sin(2 * np.pi * 4 * tt)
    dw = A * 2 * np.pi * 4 * np.cos(2 * np.pi * 4 * tt)
    smp = {"w": w, "dw": dw, "U": U, "t": tt, "rec": rec, "lines": np.zeros(0),
           "learned": -2e-3 * np.tanh(dw / 3e-3), "coef": np.zeros(0)}  # fmt: skip
    found = rivals(smp)
    forms = [tr[0].expression for tr in found]
    print(forms, [round(tr[1], 3) for tr in found])
    assert sum(f in ("c * dw", "c * U*dw", "c * U**2*dw") for f in forms) == 1
    assert "F_c * tanh(dw / v_s)" in forms
