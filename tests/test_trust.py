"""Trust: a fit that is not converged, or does not explain its data, says so; diagnose
names only significant, plausible effects, on the features the records carry."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax._diagnosis.judge import not_named
from feh_jax._fit import StopRule, levenberg_marquardt
from feh_jax.cli import _save, main

FAST = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=2)


def test_local_minimum_is_not_converged():
    """A Jacobian of the wrong sign: no step ever reduces chi2, the damping grows past its
    limit; that is a local minimum of the solver, never convergence."""

    def evaluate(th):
        return th.copy(), -np.ones((1, 1, 1)), ()

    res = levenberg_marquardt(
        evaluate, np.array([[1.0]]), np.ones((1, 1, 1)), 50, StopRule(patience=99)
    )
    assert res.stop[0] == "local_minimum"
    assert not res.converged(0) and res.message(0).startswith("not converged")


@pytest.fixture(scope="module")
def by_L(model, table):
    """A record divided by L by mistake: 82 mm amplitude on a 0.108-m beam."""
    tr = fj.simulate(model, 0.63, table, t1=40.0, fs=60.0, w0=8e-3)
    t, w = np.asarray(tr.t), np.asarray(tr.w)
    sel = t >= 10.0
    rec = fj.Record(t=t[sel] - 10.0, w=w[sel] / float(model.beam.L), U=0.63, name="byL")
    return fj.calibrate(model, rec, table=table, progress=False)


def test_inadequate_calibration_is_flagged(by_L):
    res = by_L
    assert not (res.converged and "local minimum" in res.message)
    assert res.adequacy["explained"] is False
    assert {"chi2", "dof", "p_value", "explained", "unexplained"} <= set(res.adequacy)
    assert res.adequacy["unexplained"] and "the library does not explain" in res.message
    # Uncertainties are inflated by sqrt(reduced chi2), or infinite where unidentifiable;
    # never the +-1e-52 of a degenerate Jacobian.
    assert res.uncertainty_inflation > 10
    for k, s in res.uncertainty.items():
        assert s == np.inf or s > 1e-3 * abs(res.parameters[k]), (k, s)
    assert set(res.unidentifiable) <= set(res.uncertainty)


def test_cli_written_calibration_loads(by_L, tmp_path):
    path = tmp_path / "calibration.json"
    _save(path, by_L, ["a warning"])  # as the CLI writes it
    back = fj.CalibrationResult.load(path)
    assert (
        back.warnings == ["a warning"] and back.adequacy == json.loads(path.read_text())["adequacy"]
    )
    d = json.loads(path.read_text())
    d["gamma_typo"] = 1
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="unknown keys"):
        fj.CalibrationResult.load(path)


def test_out_of_library_line_is_not_explained(model, table):
    """A constant-frequency 5-Hz vibration of the camera mount added to every record: not
    shedding (its frequency does not scale with U), not in the library."""
    camp = fj.synthetic_campaign(model, table, (0.59, 0.63), T=20.0, fs=60.0, noise=2e-4, seed=3)
    recs = []
    for r in camp.records:
        w = r.w + 1e-3 * np.sin(2 * np.pi * 5.0 * r.t + 0.3)
        recs.append(fj.Record(t=r.t, w=w, U=r.U, name=r.name))
    d = fj.diagnose(model, fj.Campaign("mount", tuple(recs)), table, settings=FAST, progress=False)
    print(d.verdict)
    assert d.adequacy["explained"] is False
    assert "the library does not explain these data" in d.verdict
    assert any(u["feature"].startswith("line") for u in d.adequacy["unexplained"])
    assert "5 Hz" in d.verdict and "does not scale with U" in d.verdict


def test_cli_diagnose_embedded_record_names_nothing(tmp_path):
    """The paper's model on its own reconstructed record (a fitted sine plus noise): no
    harmonic is carried, nothing is named."""
    t, w = fj.reconstructed_record()
    camp = fj.Campaign("fig4", (fj.Record(t=t, w=w, U=fj.U_DEFAULT, name="fig4"),))
    manifest = fj.save_campaign(camp, tmp_path / "camp")
    out = tmp_path / "diag"
    r = CliRunner().invoke(main, ["diagnose", str(manifest), "--out", str(out), "--no-figures"])
    assert r.exit_code == 0, r.output
    d = json.loads((out / "diagnosis.json").read_text())
    print(d["verdict"])
    assert d["named_effects"] == []
    # The harmonics of a fitted sine are not carried: they do not enter chi^2.
    assert "h3" not in d["disagreement"]["per_record"][0]["z"]
    assert {"chi2", "dof", "p_value", "explained", "unexplained"} <= set(d["adequacy"])


def test_refused_candidate_is_reported_with_its_numbers():
    """A refused candidate: added mass of 0.39 +- 0.35 kg (about 100 VI masses, 1.1 sigma)
    passes no gate but the BIC one; it is reported as such."""
    info = fj.AddedMass.meta["m_a"]
    top = {
        "effect": "added_mass",
        "score": 12.0,
        "coefficients": {"m_a": 0.39},
        "uncertainty": {"m_a": 0.35},
        "z": {"m_a": 0.39 / 0.35},
        "significant": False,
        "plausible": info.plausible(0.39),
        "admissible": info.admissible(0.39),
    }
    reason = not_named(top, FAST)["reason"]
    assert "m_a = 0.39 +- 0.35" in reason and "not significant (m_a at 1.1 sigma" in reason
    assert "implausible" in reason and "BIC drop" not in reason
    assert not info.plausible(0.39) and info.plausible(3e-3)
