"""A finite run that leaves the bounded regime is a status, not a number (issue 20, item 4):
the calibrated model that a figure drew at 400,000 mm is not drawn, its JSON numbers are
null and the verdict says the run failed, by the one definition of `feh_jax._bounded`."""

import json
import types

import numpy as np
import pytest

import feh_jax as fj
from feh_jax import plots
from feh_jax._bounded import row_status, run_status
from feh_jax._calibration_report import record_report
from feh_jax._jsonio import strict_json
from feh_jax._loss import LossSettings
from feh_jax._validity import deflection_limit
from feh_jax._verdict import judge, model_features

L = 0.108


@pytest.fixture(scope="module")
def escaped(model):
    """The default model with beta = 3.3 at U = 0.63 m/s: no solver failure, and the tip
    runs to 310 m (measured), the "calibrated model at 400,000 mm" of the issue."""
    return model.set("effects.fluid_beam_position.beta", 3.3)


@pytest.fixture(scope="module")
def camp(model, table):
    return fj.synthetic_campaign(model, table, (0.63,), T=14.0, fs=60.0, noise=2e-4, seed=3)


def test_one_definition():
    t = np.linspace(0.0, 1.0, 50)
    lim = 0.127
    assert run_status(9e-3 * np.sin(t), L, lim) == "ok"
    assert run_status(0.02 * np.sin(20 * t), L, lim) == "past_small_deflection"
    assert run_status(310.0 * t, L, lim) == "unbounded"
    assert run_status(np.r_[t, np.nan], L, lim) == "failed"
    assert run_status(t, L, lim, solver_ok=False) == "failed"
    assert row_status(np.stack([1e-3 * t, 400.0 * t]), L) == ["ok", "unbounded"]


def test_unbounded_window_is_a_failed_verdict_with_null_numbers(camp):
    r = camp.records[0]
    ts = np.arange(0.0, 12.0, 1 / 60.0)
    mask = (ts >= 6.0).astype(float)
    w = (400.0 * np.sin(2 * np.pi * 3.6 * ts))[None]  # finite: no solver failure
    a = judge([r], w, ts, mask, LossSettings(), 6.0, 2, L=L)
    assert a.status == "failed" and a.failed == (r.name,)
    assert "left the bounded regime" in a.verdict and "e+" not in a.verdict
    d = strict_json(a.to_dict())
    assert d["chi2"] is None and d["failed_records"] == [r.name]
    feats = model_features(w, ts, mask, np.zeros((1, 0)), [9e-3], LossSettings(), L)
    assert np.all(np.isnan(feats))
    (rec,) = strict_json(record_report(camp, w, ts, mask, L))
    assert rec["model_status"] == "unbounded"
    assert rec["frequency_model_Hz"] is None and rec["amplitude_model_m"] is None
    # Without the bound (the old behaviour of a caller that passes none): judged as numbers.
    assert judge([r], w, ts, mask, LossSettings(), 6.0, 2).status != "failed"


def test_figure_does_not_draw_an_unbounded_model(
    camp, model, table, escaped, tmp_path, monkeypatch
):
    assert deflection_limit(model) < 1.0
    seen = []
    draw = plots.fig5_comparison
    monkeypatch.setattr(
        plots, "fig5_comparison", lambda *a, **k: seen.append(k["mod_status"]) or draw(*a, **k)
    )
    result = types.SimpleNamespace(model=escaped, history=[])
    (path,) = plots.calibration_figures(camp, result, table, str(tmp_path))
    assert seen == ["unbounded"] and (tmp_path / "fig5_record00.png").exists()
    r = camp.records[0]
    fig = draw(r.t, r.w, r.t, 400.0 * r.w, mod_label="calibrated model", mod_status="unbounded")
    a, b = fig.axes
    assert len(a.lines) == 1 and len(b.lines) == 1  # the record only
    assert "unbounded" in a.texts[0].get_text() and "not drawn" in a.texts[0].get_text()


def test_sweep_lane_past_the_beam_length_is_unbounded(model, table, tmp_path):
    """gamma = 0.5 at 0.63 m/s: finite samples, the solver content, the tip at 0.18 m on a
    0.108-m beam; the lane was `left_table` with an amplitude of 0.165 m."""
    res = fj.sweep(model.set("effects.fluid_beam_velocity.gamma", 0.5), [0.63], table)
    assert res.status == ["unbounded"] and "unbounded" in fj.STATUS
    assert np.isnan(res.amplitude_m[0]) and np.isnan(res.frequency_Hz[0])
    res.save_json(tmp_path / "sweep.json")
    d = json.loads((tmp_path / "sweep.json").read_text())
    assert d["amplitude_m"] == [None] and d["status"] == ["unbounded"]
    plots.sweep_figure(res, tmp_path / "sweep.png")


def test_synthetic_campaign_refuses_an_escaped_model(escaped, table):
    # Data are made only of bounded runs, by the same definition as every verdict.
    with pytest.raises(ValueError, match=r"U = 0.63 m/s the tip left any bounded.*> L = 0.108"):
        fj.synthetic_campaign(escaped, table, (0.63,), T=6.0, fs=60.0, noise=0.0)
