"""Harmonic analysis and the power balance of Sec. 3.2."""

import numpy as np
import pytest

import feh_jax as fj


def test_dominant_harmonic_recovers_a_noisy_sine():
    rng = np.random.default_rng(1)
    t = np.arange(0, 45, 1 / 60)
    w = 0.0089 * np.sin(2 * np.pi * 3.6 * t + 0.3) + 0.001 * np.sin(2 * np.pi * 10.8 * t)
    w = w + 2e-4 * rng.standard_normal(t.size) + 3e-4
    h = fj.dominant_harmonic(t, w)
    assert h["frequency_Hz"] == pytest.approx(3.6, rel=1e-5)
    assert h["amplitude_m"] == pytest.approx(0.0089, rel=5e-3)
    assert h["harmonics_m"][2] == pytest.approx(0.001, rel=0.05)
    assert h["offset_m"] == pytest.approx(3e-4, abs=2e-5)


def test_amplitude_spectrum_peak_is_the_amplitude():
    t = np.arange(0, 40, 0.01)
    f, A = fj.amplitude_spectrum(t, 0.002 * np.sin(2 * np.pi * 2.5 * t))
    k = np.argmax(A)
    assert f[k] == pytest.approx(2.5, abs=0.03) and A[k] == pytest.approx(0.002, rel=0.02)


def test_steady_part_and_periods():
    t = np.linspace(0, 10, 1001)
    ts, ws = fj.steady_part(t, np.sin(2 * np.pi * t), 0.5)
    assert ts[0] >= 5.0
    i0, i1 = fj.whole_periods(ts, ws)
    assert (ts[i1] - ts[i0]) == pytest.approx(round(ts[i1] - ts[i0]), abs=0.011)
    assert fj.whole_periods(ts, np.ones_like(ts)) is None
    with pytest.raises(ValueError, match="discard"):
        fj.steady_part(t, t, 1.0)


def test_power_balance_closes(model, table):
    tr = fj.simulate(model, 0.63, table, t1=30.0, fs=400.0)
    bal = fj.power_balance(tr)
    assert bal["periods"] > 40
    # The model conserves energy over a cycle: the balance closes to the axial term's power.
    assert bal["closure_residual"] < 1e-3
    assert bal["P_f_to_b_W"] > 0 and bal["P_f_to_VI_W"] < 0  # net power from fluid to beam
    expected = abs(bal["P_axial_tip_force_W"]) / bal["P_f_to_b_W"]
    assert bal["relative_error"] == pytest.approx(expected, rel=0.05, abs=2e-4)
    # Eq. 19: the beta-term averages out over whole periods.
    assert abs(bal["P_fluid_beam_position_W"]) < 1e-3 * bal["P_f_to_b_W"]
    # Eq. 19 closed form: 2 gamma zeta omega10 mean(Adot^2).
    md = model.modal()
    t = np.asarray(tr.t)
    sel = (t >= bal["t_start_s"]) & (t < bal["t_end_s"])
    Ad = np.asarray(tr.y[:, 1])[sel]
    eq19 = 2 * 0.0626 * float(md.zeta) * float(md.omega10) * np.mean(Ad**2)
    assert bal["P_fluid_beam_velocity_W"] == pytest.approx(eq19, rel=1e-12)


def test_power_balance_no_oscillation(model, zero_table):
    import dataclasses

    m = dataclasses.replace(model, effects=())
    tr = fj.simulate(m, 0.63, zero_table, t1=2.0, fs=50.0, w0=0.0)
    assert np.isnan(fj.power_balance(tr)["relative_error"])
