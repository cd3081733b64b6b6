"""One verdict for the same data (issue 20): a record without a cycle above its noise is
never fitted, zero degrees of freedom never pass for explained, a failed simulation is a
status (never a penalty number), and calibrate and diagnose judge by the same test."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax._adequacy import adequacy
from feh_jax._diagnosis.measure import Data
from feh_jax._jsonio import strict_json
from feh_jax._loss import LossSettings
from feh_jax._verdict import judge, rest_growth, signal, smallest_cycle
from feh_jax.cli import main

FAST = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=1)


def _noise(U=0.63, T=45.0, fs=60.0, sd=2e-4, seed=0):
    t = np.arange(0.0, T, 1.0 / fs)
    w = sd * np.random.default_rng(seed).standard_normal(t.size)
    return fj.Record(t=t, w=w, U=U, name="noise")


@pytest.fixture(scope="module")
def one_record(model, table):
    return fj.synthetic_campaign(model, table, (0.63,), T=30.0, fs=60.0, noise=2e-4, seed=1)


def test_pure_noise_carries_no_cycle(one_record):
    lines, reason = signal([_noise()])
    assert not lines[0]["above_noise"] and "no oscillation above the noise" in reason
    assert signal(one_record.records) == (signal(one_record.records)[0], None)


def test_record_far_below_the_model_is_a_unit_error(one_record):
    r = one_record.records[0]
    small = fj.Record(t=r.t, w=r.w / 1000.0, U=r.U, name="mm_as_m")
    # The noise scales with the record: the cycle is still above it.
    assert signal([small])[1] is None
    a_model = r.harmonic()["amplitude_m"]
    reason = signal([small], [a_model])[1]
    assert "1000x below anything the model produces" in reason and "check the unit" in reason


def test_unit_check_against_the_smallest_cycle_the_model_can_hold(model, table, one_record):
    """The unit check compares with the smallest cycle over the free damping (the start's,
    extrapolated toward the Hopf point for the record's length), not the start's cycle: a
    record in m divided by 1000 once more is flagged; a real cycle 24 times below the start's
    (a strong quadratic damping, c_q at its bound, that the start lacks: a missing effect for
    diagnose to find) is not."""
    r = one_record.records[0]
    a0 = [r.harmonic()["amplitude_m"]]  # the start's cycle (the data are the start's)
    growth = rest_growth(model, table, [r])
    assert growth[0] > 1.0  # 22.8 1/s: the rest is far from its Hopf point
    small = fj.Record(t=r.t, w=r.w / 1000.0, U=r.U, name="mm_as_m")
    reason = signal([small], a0, growth)[1]
    assert "check the unit" in reason and "smallest cycle in a 30-s record" in reason, reason
    truth = model.with_effect(fj.QuadraticDamping(c_q=1e4))
    (damped,) = fj.synthetic_campaign(truth, table, (0.63,), T=30.0, noise=5e-5, seed=2).records
    assert a0[0] / damped.harmonic()["amplitude_m"] > 20
    assert signal([damped], a0, growth)[1] is None
    assert "check the unit" in signal([damped], a0)[1]  # against the start's cycle alone
    assert float(smallest_cycle(a0[0], growth[0], 30.0)) < a0[0]


def test_calibrate_and_diagnose_refuse_pure_noise(model, table):
    rec = _noise()
    res = fj.calibrate(model, rec, table=table, progress=False)
    assert res.fit_status == "no signal" and res.adequacy["explained"] is False
    assert "no oscillation above the noise" in res.adequacy["verdict"]
    assert res.iterations == 0 and "the parameters are the start" in res.message
    d = fj.diagnose(model, fj.Campaign("noise", (rec,)), table, settings=FAST, progress=False)
    assert d.named_effects == [] and d.adequacy["status"] == "no signal"
    assert "no oscillation above the noise" in d.verdict and "adequate" not in d.verdict


def test_cli_refuses_pure_noise(tmp_path):
    manifest = fj.save_campaign(fj.Campaign("noise", (_noise(),)), tmp_path / "camp")
    for cmd, name in (("calibrate", "calibration.json"), ("diagnose", "diagnosis.json")):
        out = tmp_path / cmd
        r = CliRunner().invoke(main, [cmd, str(manifest), "--out", str(out), "--no-figures"])
        assert r.exit_code != 0 and "no oscillation above the noise" in r.output, r.output
        assert not (out / "params.json").exists()  # nothing fitted: no params.json as a fit
        d = json.loads((out / name).read_text())
        assert d["adequacy"]["status"] == "no signal" and d["adequacy"]["explained"] is False


def test_zero_degrees_of_freedom_cannot_judge():
    a = adequacy([0.1, -0.2], ["log_frequency", "log_amplitude"], ["r", "r"], 2)
    assert a.status == "cannot judge" and a.explained is False
    assert "cannot be tested" in a.verdict and a.to_dict()["status"] == "cannot judge"
    b = adequacy([0.1, -0.2, 0.3], ["log_frequency", "log_amplitude", "offset"], ["r"] * 3, 2)
    assert b.status == "explained" and "features judged: log_frequency" in b.verdict


def test_short_record_cannot_judge(one_record):
    r = one_record.records[0]
    keep = r.t < 3.0
    short = fj.Record(t=r.t[keep], w=r.w[keep], U=r.U, name="short")
    ts = np.arange(0.0, 6.0, 1 / 60.0)
    a = judge([short], np.sin(ts)[None], ts, np.ones(ts.size), LossSettings(), 6.0, 2)
    assert a.status == "cannot judge" and "fewer than two windows" in a.verdict


def test_failed_simulation_is_a_status(one_record):
    r = one_record.records[0]
    ts = np.arange(0.0, 6.0, 1 / 60.0)
    w = np.full((1, ts.size), np.nan)
    a = judge([r], w, ts, np.ones(ts.size), LossSettings(), 6.0, 2)
    assert a.status == "failed" and a.unexplained == [] and "simulation failed" in a.verdict
    d = strict_json(a.to_dict())
    assert d["chi2"] is None and d["failed_records"] == [r.name]
    assert "1e+03" not in a.verdict and "all of one sign" not in a.verdict


def test_model_features_never_copy_the_data():
    """A feature that does not count (weight 0) has no model value; a failed record's
    features (the failure penalty on its residuals) are NaN, never 2e31 Hz."""
    target = np.log([[3.6, 0.01, 1.0, 1.0, 1.0], [3.7, 0.012, 1.0, 1.0, 1.0]])
    weight = np.array([[10.0, 10.0, 10.0, 10.0, 0.0], [10.0, 10.0, 10.0, 10.0, 0.0]])
    r = np.array([[0.1, 0.1, 0.1, 0.1, 0.0], [1e3, 1e3, 1e3, 1e3, 0.0]])
    z = np.zeros((2, 0))
    data = Data((), z, z, z, [], target, weight, weight > 0, weight, 5, 8, np.ones(2), np.ones(2))
    s = data.model_signature(r)
    assert np.isnan(s[0, 4]) and np.all(np.isnan(s[1]))
    assert s[0, 0] == pytest.approx(target[0, 0] + 0.01)


@pytest.fixture(scope="module")
def one_diagnosis(model, table, one_record):
    return fj.diagnose(model, one_record, table, settings=FAST, progress=False)


def test_one_record_one_verdict(model, table, one_record, one_diagnosis):
    """A one-record campaign: calibrate and diagnose judge by the same test on the same
    features, and the right model is explained by both."""
    res = fj.calibrate(model, one_record, table=table, progress=False, max_iter=10)
    d = one_diagnosis
    a, b = res.adequacy, d.adequacy
    print(a["verdict"], "|", b["verdict"])
    assert a["features"] == b["features"] and "log_amplitude" in a["features"]
    assert a["dof"] > 0 and b["dof"] > 0
    assert a["status"] == b["status"] == "explained"
    for rec in d.disagreement["per_record"]:
        assert rec["h3_model"] != rec["h3_data"] and rec["model_status"] == "ok"


def test_every_model_feature_in_diagnosis_json_is_the_models(
    model, table, one_record, one_diagnosis, tmp_path
):
    """Every model value that diagnosis.json writes per record (`*_model`, the final gap's
    errors, the start's before calibration) equals the feature of a fresh simulation of the
    model it names (`params`, the given start), by the public `fj.simulate` and
    `fj.signature`, never a data value. Nothing is named here, so the located model (the
    calibrated start) is the final one. Tolerance: the spread of each feature over windows
    started at eight phases of one period (the leakage of a finite window, the scale on
    which a window's features are defined); the run's fixed step and window give the same
    numbers to ~1e-15 (measured)."""
    path = tmp_path / "diagnosis.json"
    one_diagnosis.save(path)
    d = json.loads(path.read_text())
    assert d["named_effects"] == [] and d["adequacy"]["status"] == "explained"
    (per,) = d["disagreement"]["per_record"]
    r = one_record.records[0]
    h = r.harmonic()
    a_ref, f0 = h["amplitude_m"], h["frequency_Hz"]
    # The run's simulation: fixed step min(10 ms, 1/(12 f0)) from the record's amplitude,
    # sampled at max(50 Hz, the record's rate) over transient + window (DiagnoseSettings).
    fs, dt = max(50.0, r.fs), min(1e-2, 1.0 / (12.0 * f0))
    n = int(round((FAST.transient + FAST.window) * fs)) + 1
    shifts = np.round(np.arange(8) / (8 * f0) * fs).astype(int)
    ts = np.arange(n + shifts[-1]) / fs

    def features(m):
        w = np.asarray(fj.simulate(m, r.U, table, ts=ts, w0=a_ref, adaptive=False, dt=dt).w)
        rows = []
        for k in shifts:  # k = 0: the run's own window
            sel = slice(k + int(round(FAST.transient * fs)), k + n)
            sig = np.asarray(fj.signature(ts[sel], w[sel], np.zeros(0), a_ref, LossSettings()))
            rows.append(
                [np.exp(sig[0]), np.exp(sig[1]), sig[2] * a_ref, sig[3], sig[4]]
            )  # fmt: skip
        return np.array(rows[0]), np.ptp(np.array(rows), axis=0)

    final, spread = features(fj.model_from_dict(d["params"]))
    names = ["frequency_model_Hz", "amplitude_model_m", "offset_model_m", "h2_model", "h3_model"]
    written = np.array([per[k] for k in names])
    assert np.all(np.abs(written - final) <= spread), (written, final, spread)
    data = np.array([per["frequency_data_Hz"], per["amplitude_data_m"]])
    start, start_spread = features(model)  # before calibration: the given model
    for gap, row, sp in (
        (d["gap_final"], final, spread),
        (d["gap_initial"], final, spread),
        (d["gap_initial"]["before_calibration"], start, start_spread),
    ):
        err = np.array([gap["frequency_error"][0], gap["amplitude_error"][0]])
        assert np.all(np.abs(data * (1 + err) - row[:2]) <= sp[:2]), (gap, row, sp)


def test_record_1000x_too_small_names_nothing(model, table, one_record):
    """A record in m divided by 1000 once more: far below any cycle of the model."""
    r = one_record.records[0]
    small = fj.Campaign("small", (fj.Record(t=r.t, w=r.w / 1000.0, U=r.U, name="small"),))
    d = fj.diagnose(model, small, table, settings=FAST, progress=False)
    print(d.verdict)
    assert d.named_effects == [] and "check the unit" in d.verdict
    assert d.adequacy["explained"] is False
    res = fj.calibrate(model, small, table=table, progress=False, max_iter=5)
    print(res.adequacy["verdict"])
    assert res.adequacy["explained"] is False and "check the unit" in res.adequacy["verdict"]


def test_cli_failed_calibration_exits_non_zero(tmp_path, monkeypatch, model, one_record):
    """A calibration whose fitted model's simulation fails is no fit: exit 1, the JSON says
    `fit_status: failed`, and no params.json passes for one."""
    import feh_jax._calibrate as cal
    from feh_jax._calibration_report import no_signal_result

    def failed(m, *a, **k):
        res = no_signal_result(m, ("m",), {"m": "vi.m"}, "simulation failed", 0.0)
        return dataclasses.replace(res, fit_status="failed")

    monkeypatch.setattr(cal, "calibrate", failed)
    manifest = fj.save_campaign(one_record, tmp_path / "camp")
    out = tmp_path / "cal"
    r = CliRunner().invoke(main, ["calibrate", str(manifest), "--out", str(out), "--no-figures"])
    assert r.exit_code != 0 and "no valid fit (failed)" in r.output, r.output
    assert not (out / "params.json").exists()
    assert json.loads((out / "calibration.json").read_text())["fit_status"] == "failed"


def test_backward_check_wording_follows_the_sign():
    from feh_jax._diagnosis.report import _removed_text

    up = _removed_text([{"effect": "a", "backward_delta_bic": 3.25}])
    down = _removed_text([{"effect": "b", "backward_delta_bic": -314.7}])
    assert "a (BIC up by only 3.2 without it)" in up
    assert "b (BIC lower by 314.7 without it)" in down and "-314" not in down
