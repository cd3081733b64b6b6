"""Measured channels (issue 18): observation, bad input, and calibration on V, w+V, loads."""

import json
import time

import numpy as np
import pytest

import feh_jax as fj
from feh_jax._channels import parse_channel

R_LOAD = 5e5  # ohm, near the default patch's optimum at 0.6 m/s


@pytest.fixture(scope="module")
def piezo():
    return fj.default_piezo_model(R_LOAD)


@pytest.fixture(scope="module")
def fine(piezo, table):
    """A finely sampled run (2 kHz) of the piezo model at 0.62 m/s."""
    return fj.simulate(piezo, 0.62, table, t1=4.0, fs=2000.0, w0=6e-3)


def test_tip_point_is_w(piezo, table, fine):
    L = float(piezo.beam.L)
    assert np.allclose(fj.observe_channel(piezo, fine, f"w@{L!r}", table), fine.w, atol=1e-13)
    mid = np.asarray(fj.observe_channel(piezo, fine, "w@0.05", table))
    xi = 0.05 / L
    z = [fj.mode_shape(xi, lam) for lam in fj.cantilever_roots(piezo.n_modes)]
    A = np.asarray(fine.y)[:, : piezo.n_modes]
    assert np.allclose(mid, A @ np.array(z), atol=1e-13)  # the mode shapes, by NumPy
    assert 0 < np.std(mid) < np.std(np.asarray(fine.w))


def test_a_vi_is_the_second_derivative_of_w(piezo, table, fine):
    a = np.asarray(fj.observe_channel(piezo, fine, "a_vi", table))
    w, h = np.asarray(fine.w), 1.0 / 2000.0
    fd = (w[2:] - 2 * w[1:-1] + w[:-2]) / h**2
    # The difference quotient's error, not a_vi's: 3.2e-4 of max |a| at 2 kHz, 6e-5 at
    # 8 kHz (measured); a wrong sign or mode would be O(1).
    assert np.max(np.abs(a[1:-1] - fd)) < 5e-4 * np.max(np.abs(a))


def test_v_matches_the_power_module(piezo, fine):
    V = np.asarray(fj.observe_channel(piezo, fine, "V"))
    pb = fj.power_balance(fine, discard=0.5)
    t = np.asarray(fine.t)
    assert np.allclose(V, np.asarray(fine.out["V"]))
    # P_el of the power module is the mean of V^2/R over its whole periods.
    assert np.mean(V[t > 2.0] ** 2) / R_LOAD == pytest.approx(pb["P_el_W"], rel=0.05)


def test_channel_names():
    assert parse_channel("w@0.08") == ("w@", 0.08)
    assert parse_channel("V") == ("V", None)
    for bad, match in [("v", "unknown channel 'v'"), ("w@x", "w@<x in m>"), ("a", "expected")]:
        with pytest.raises(ValueError, match=match):
            parse_channel(bad, "r.csv")


def _v_record(t, V, **kw):
    return fj.Record(t=t, w=None, U=0.62, channels={"V": V}, name="r", **kw)


def test_bad_channel_input(model, piezo, table, fine, tmp_path):
    t = np.arange(1200) / 60.0
    V = 10 * np.sin(2 * np.pi * 3.6 * t)
    with pytest.raises(ValueError, match="x = 0.2 m is outside the beam"):
        fj.observe_channel(piezo, fine, "w@0.2", table)
    with pytest.raises(ValueError, match="needs the model's electrical block"):
        fj.observe_channel(model, fine, "V", table)
    with pytest.raises(ValueError, match="unknown channel 'volts'"):
        fj.observe_channel(piezo, fine, "volts", table)
    rec = fj.Record(t=t, w=1e-4 * V, U=0.62, R=1e5, name="r")
    with pytest.raises(ValueError, match="record 'r': a load R = 100000 ohm is given but"):
        fj.calibrate(model, rec, table, progress=False)
    with pytest.raises(ValueError, match="record 'r': channel V \\(voltage\\) needs"):
        fj.calibrate(model, _v_record(t, V), table, progress=False)
    rec = fj.Record(t=t, w=None, U=0.62, channels={"w@0.3": V * 1e-4}, name="r")
    with pytest.raises(ValueError, match="record 'r': channel 'w@0.3': x = 0.3 m is outside"):
        fj.calibrate(piezo, rec, table, progress=False)
    with pytest.raises(ValueError, match="r, row 5: non-finite V"):
        _v_record(t, np.where(np.arange(len(t)) == 3, np.nan, V))
    with pytest.raises(ValueError, match="the load R must be > 0"):
        _v_record(t, V, R=-3.0)
    # CSV and manifest: the file and the column, or the record, are named.
    p = tmp_path / "v.csv"
    p.write_text("t,volts\n" + "".join(f"{a},{b}\n" for a, b in zip(t, V, strict=True)))
    with pytest.raises(ValueError, match="v.csv: column volts: unknown channel 'volts'"):
        fj.load_record(p, U=0.62)
    p.write_text("t,V\n" + "".join(f"{a},{b}\n" for a, b in zip(t, V, strict=True)))
    m = tmp_path / "c.json"
    m.write_text(json.dumps({"records": [{"file": "v.csv", "U": 0.62, "channels": {"Vx": 1}}]}))
    with pytest.raises(ValueError, match="records\\[0\\] \\(v.csv\\): channels: unknown channel"):
        fj.load_campaign(m)
    m.write_text(json.dumps({"records": [{"file": "v.csv", "U": 0.62, "R": "1e5"}]}))
    with pytest.raises(ValueError, match="R must be a load > 0 in ohm, or null"):
        fj.load_campaign(m)


def test_campaign_of_voltages_loads_and_round_trips(tmp_path):
    t = np.arange(1200) / 60.0
    V = 10 * np.sin(2 * np.pi * 3.6 * t)
    p = tmp_path / "v.csv"
    p.write_text("t,V\n" + "".join(f"{a},{b}\n" for a, b in zip(t, V, strict=True)))
    m = tmp_path / "c.json"
    entry = {"file": "v.csv", "U": 0.62, "R": None, "channels": {"V": 0.2}}
    m.write_text(json.dumps({"records": [entry, dict(entry, R=2e5)]}))
    c = fj.load_campaign(m)
    r0, r1 = c.records
    assert r0.w is None and r0.measured == ("V",) and np.isinf(r0.R) and r1.R == 2e5
    assert r0.noise == {"V": 0.2} and r0.fit == ("V",)
    back = fj.load_campaign(fj.save_campaign(c, tmp_path / "out"))
    assert np.allclose(back.records[1].channel("V"), V) and back.records[1].R == 2e5
    assert np.isinf(back.records[0].R) and back.records[0].noise == {"V": 0.2}


def test_voltage_in_millivolts_warns(piezo, table):
    """A voltage in mV read as V: 1000x the model's amplitude, a warning naming the column."""
    tr = fj.simulate(piezo, 0.62, table, t1=30.0, fs=50.0, w0=6e-3)
    t, V = np.asarray(tr.t), np.asarray(tr.out["V"])
    s = t >= 10.0
    rec = fj.Record(t=t[s] - 10, w=None, U=0.62, channels={"V": 1e3 * V[s]}, R=R_LOAD, name="mv")
    sim = fj.SimSettings(window=5.0)
    with pytest.warns(fj.ChannelWarning, match="record 'mv', column V: amplitude .* is the"):
        res = fj.calibrate(piezo, rec, table, free=("C_p",), sim=sim, max_iter=2, progress=False)
    assert "a voltage in mV read as V" in res.message


def test_cli_simulate_writes_channels(tmp_path):
    from click.testing import CliRunner

    from feh_jax.cli import main

    out = tmp_path / "s.csv"
    args = ["simulate", "--t1", "2", "--fs", "50", "--out", str(out)]
    r = CliRunner().invoke(main, args + ["--channel", "w@0.05", "--channel", "a_vi"])
    assert r.exit_code == 0, r.output
    head = out.read_text().splitlines()[0].split(",")
    assert head[-2:] == ["w@0.05", "a_vi"]
    args[-1] = str(tmp_path / "bad.csv")
    r = CliRunner().invoke(main, args + ["--channel", "w@0.5"])
    assert (
        r.exit_code != 0 and "Error: --channel: channel 'w@0.5': x = 0.5 m is outside" in r.output
    )
    r = CliRunner().invoke(main, args + ["--channel", "V"])
    assert r.exit_code != 0 and "channel V (voltage) needs the model's electrical block" in r.output


# ----------------------------------------------------------------- proofs (slow)
# Hidden parameters: the patch's coupling and capacitance and gamma off the defaults.
HIDDEN = {
    "electrical.Gamma": 1.1,
    "electrical.C_p": 0.92,
    "effects.fluid_beam_velocity.gamma": 1.06,
}
SPEEDS = (0.58, 0.6, 0.62, 0.64)  # inside the force table, below static divergence


def hidden_model(R, scale=HIDDEN):
    m = fj.default_piezo_model(R)
    for k, f in scale.items():
        m = m.set(k, f * float(m.get(k)))
    return m


def channel_campaign(model, table, speeds, loads, channels, noise=0.02, T=30.0, seed=0):
    """Records of `channels` (each with white noise of `noise` times its amplitude) at each
    (speed, load); the first 10 s of each run are cut."""
    rng = np.random.default_rng(seed)
    recs = []
    for U in speeds:
        for R in loads:
            m = model.set("electrical.R", np.inf if R is None else R)
            tr = fj.simulate(m, U, table, t1=10.0 + T, fs=50.0, w0=6e-3)
            t = np.asarray(tr.t)
            s = t >= 10.0
            sig = {c: np.asarray(fj.observe_channel(m, tr, c, table))[s] for c in channels}
            sig = {
                c: v + noise * np.std(v) * 2**0.5 * rng.standard_normal(v.size)
                for c, v in sig.items()
            }
            w = sig.pop("w", None)
            name = f"U{U:.2f}_R{R:.0e}" if R else f"U{U:.2f}_open"
            recs.append(fj.Record(
                t=t[s] - 10.0, w=w, U=U, channels=sig, R=np.inf if R is None else R, name=name,
                noise={},
            ))  # fmt: skip
    return fj.Campaign(name="proof", records=tuple(recs))


def _report(res, truth, t0):
    out = {k: (v, res.uncertainty[k], v / truth[k] - 1) for k, v in res.parameters.items()}
    a = res.adequacy
    print(f"\n{out}\nchi2/dof = {a['chi2']:.4g}/{a['dof']}, p = {a['p_value']:.3g}, "
          f"{time.perf_counter() - t0:.1f} s")  # fmt: skip


def _truth(keys):
    m = hidden_model(R_LOAD)
    return {k: float(m.get(m.resolve(k))) for k in keys}


def test_voltage_only_calibrates_the_patch(table):
    """Voltage across a known load at four speeds, 2 % noise: Gamma and C_p within 3 %,
    gamma within 5 %, and the fit explains the records."""
    t0 = time.perf_counter()
    camp = channel_campaign(hidden_model(R_LOAD), table, SPEEDS, [R_LOAD], ["V"])
    free = ("gamma", "Gamma", "C_p")
    res = fj.calibrate(fj.default_piezo_model(R_LOAD), camp, table, free=free, progress=False)
    truth = _truth(free)
    _report(res, truth, t0)
    assert res.adequacy["explained"] is True, res.message
    assert res.adequacy["channels"]["V"]["status"] == "explained"
    for k, tol in (("Gamma", 0.03), ("C_p", 0.03), ("gamma", 0.05)):
        assert res.parameters[k] == pytest.approx(truth[k], rel=tol), k
    assert not res.unidentifiable


def test_w_only_leaves_the_patch_unidentified(table):
    """Tip records in open circuit: the patch acts only through Gamma^2 / C_p (its
    stiffening), so Gamma and C_p are reported as not identifiable, not with a tiny sigma,
    while gamma and the combination Gamma^2 / C_p are found. (Windows of 5 s: six per
    record for the adequacy test's scatter; with three, chi2 = 68 on 6 dof at the same
    optimum, measured. Along the null direction the optimiser cannot meet its step
    criterion, so the fit says it did not converge.)"""
    t0 = time.perf_counter()
    camp = channel_campaign(hidden_model(None), table, SPEEDS[1:3], [None], ["w"])
    free = ("gamma", "Gamma", "C_p")
    sim = fj.SimSettings(window=5.0)
    res = fj.calibrate(
        fj.default_piezo_model(None), camp, table, free=free, sim=sim, progress=False
    )
    truth = _truth(free)
    _report(res, truth, t0)
    assert set(res.unidentifiable) == {"Gamma", "C_p"}, res.message
    assert np.isinf(res.uncertainty["Gamma"]) and np.isinf(res.uncertainty["C_p"])
    assert "not identifiable" in res.message
    assert res.adequacy["explained"] is True, res.message
    assert abs(res.parameters["gamma"] - truth["gamma"]) < 2 * res.uncertainty["gamma"]
    stiff = lambda d: d["Gamma"] ** 2 / d["C_p"]  # noqa: E731
    assert stiff(res.parameters) == pytest.approx(stiff(truth), rel=0.01)


def test_w_and_v_separate_the_mechanics_and_the_patch(table):
    """Tip and voltage records at three speeds: gamma, beta, Gamma and C_p each within
    2 sigma of the hidden values, with the mechanical-electrical correlations reported."""
    t0 = time.perf_counter()
    hide = dict(HIDDEN, **{"effects.fluid_beam_position.beta": 0.97})
    camp = channel_campaign(
        hidden_model(R_LOAD, hide), table, (0.58, 0.61, 0.64), [R_LOAD], ["w", "V"]
    )
    free = ("gamma", "beta", "Gamma", "C_p")
    # A step of R C_p / 16: at the default 10 ms (R C_p / 4) Gamma and C_p came out 2 %
    # (15 sigma) off while the residuals passed the test (measured; calibrate says so).
    sim = fj.SimSettings(dt=2.5e-3, window=5.0)
    start = fj.default_piezo_model(R_LOAD)
    res = fj.calibrate(start, camp, table, free=free, sim=sim, progress=False)
    m = hidden_model(R_LOAD, hide)
    truth = {k: float(m.get(m.resolve(k))) for k in free}
    _report(res, truth, t0)
    print("correlation", np.round(res.correlation["matrix"], 3).tolist())
    assert set(res.adequacy["channels"]) == {"w", "V"}
    for k in free:
        assert abs(res.parameters[k] - truth[k]) < 2 * res.uncertainty[k], k
    assert not res.unidentifiable


def _optimum(model, table, U, loads):
    """The load of the largest mean V^2/R (adaptive runs, the vertex of a parabola in
    (ln R, ln P)): independent of the calibration's sweep."""
    P = []
    for R in loads:
        tr = fj.simulate(model.set("electrical.R", R), U, table, t1=20.0, fs=50.0, w0=6e-3)
        P.append(np.mean(np.asarray(tr.out["P_el"])[np.asarray(tr.t) > 10.0]))
    c = np.polyfit(np.log(loads), np.log(P), 2)
    return float(np.exp(-c[1] / (2 * c[0])))


def test_load_sweep_finds_the_optimum_load(table):
    """Voltage records at one speed and five loads: the fitted model's optimum load within
    5 % of the hidden model's, with its sigma, next to the measured powers."""
    t0 = time.perf_counter()
    loads = [1e5, 2.5e5, 5e5, 1e6, 2e6]
    camp = channel_campaign(hidden_model(R_LOAD), table, [0.62], loads, ["V"], seed=2)
    free = ("gamma", "Gamma", "C_p")
    res = fj.calibrate(fj.default_piezo_model(R_LOAD), camp, table, free=free, progress=False)
    sweep = res.load_sweep
    _report(res, _truth(free), t0)
    # The steady optimum, on loads 15 % apart (on loads 3.3x apart its parabola is 0.3 % low).
    true_opt = _optimum(hidden_model(R_LOAD), table, 0.62, np.geomspace(2.4e5, 3.3e5, 5))
    print(
        f"optimum {sweep['optimal_load_ohm']:.5g} +- {sweep['sigma']:.3g} ohm "
        f"(stat {sweep['sigma_statistical']:.3g}, parabola {sweep['numerical_error']:.3g}), "
        f"true {true_opt:.5g}"
    )
    print("measured", sweep["measured"])
    assert sweep["optimal_load_ohm"] == pytest.approx(true_opt, rel=0.05)
    # sigma covers the truth; its statistical part alone (about 11 ohm) would not.
    assert abs(sweep["optimal_load_ohm"] - true_opt) < 2 * sweep["sigma"] < 0.05 * true_opt
    assert [p["R_ohm"] for p in sweep["measured"]] == loads
    assert len(sweep["P_model_W"]) == len(sweep["R_ohm"])


# ------------------------------------------------------------ diagnose on every channel
DIAG_SPEEDS = (0.58, 0.61, 0.64)  # inside the force table
DIAG = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=1)


def test_diagnose_on_voltage_names_a_hidden_cubic_stiffness(table):
    """A voltage-only campaign (three speeds, 2 % noise, known load) of a model with a
    hidden cubic stiffness: diagnose names it from V alone, k3 within 5 %, and the final
    model explains the V features (calibrate's per-channel adequacy)."""
    t0 = time.perf_counter()
    truth = fj.default_piezo_model(R_LOAD).with_effect(fj.CubicStiffness(k3=3e6))
    camp = channel_campaign(truth, table, DIAG_SPEEDS, [R_LOAD], ["V"], T=14.0)
    d = fj.diagnose(
        fj.default_piezo_model(R_LOAD), camp, table, settings=DIAG, progress=False,
        candidates=("cubic_stiffness", "quadratic_damping"),
    )  # fmt: skip
    k3 = d.steps[0]["coefficients_final"]["k3"] if d.steps else None
    print(d.verdict, d.adequacy["channels"], k3, f"{time.perf_counter() - t0:.1f} s")
    assert d.named_effects == ["cubic_stiffness"]
    assert d.steps[0]["coefficients_final"]["k3"] == pytest.approx(3e6, rel=0.05)
    assert d.adequacy["explained"] and d.adequacy["channels"]["V"]["status"] == "explained"
    per = d.disagreement["per_record"]
    assert [r["U"] for r in per] == list(DIAG_SPEEDS)
    # Volts are not metres: the keys carry the channel's unit.
    assert all(
        r["channel"] == "V" and r["unit"] == "V" and "amplitude_data_m" not in r for r in per
    )
    assert all(0.01 < r["amplitude_data_V"] < 100 for r in per)


def test_cli_diagnose_on_w_and_v_of_the_model_names_nothing(tmp_path, table):
    """`feh-jax diagnose` on a saved w+V campaign of the model itself: nothing named, both
    channels judged in diagnosis.json, and the figures drawn."""
    from click.testing import CliRunner

    from feh_jax.cli import main

    piezo = fj.default_piezo_model(R_LOAD)
    camp = channel_campaign(piezo, table, DIAG_SPEEDS[1:], [R_LOAD], ["w", "V"], T=14.0)
    manifest = fj.save_campaign(camp, tmp_path / "camp")
    fj.save_params(piezo, tmp_path / "params.json")
    out = tmp_path / "diag"
    args = ["diagnose", str(manifest), "--params", str(tmp_path / "params.json")]
    args += ["--out", str(out), "--window", "6", "--transient", "2", "--max-effects", "1"]
    r = CliRunner().invoke(main, args + ["--candidates", "cubic_stiffness"])
    assert r.exit_code == 0, r.output
    d = json.loads((out / "diagnosis.json").read_text())
    assert d["named_effects"] == [] and d["adequacy"]["explained"], d["verdict"]
    assert set(d["adequacy"]["channels"]) == {"w", "V"}
    assert all(c["status"] == "explained" for c in d["adequacy"]["channels"].values())
    for f in ("disagreement.png", "spectra.png", "gap.png"):
        assert (out / f).stat().st_size > 0
