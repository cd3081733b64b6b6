"""Calibration acceptance: recovery of gamma and beta from synthetic campaigns."""

import equinox as eqx
import jax
import numpy as np
import pytest

import feh_jax as fj

GAMMA, BETA = 0.0626, 3.11


def synth(model, table, U, fs=60.0, T=45.0, noise=0.0, seed=0):
    tr = fj.simulate(model, U, table, t1=T + 10.0, fs=fs, w0=8e-3)
    t, w = np.asarray(tr.t), np.asarray(tr.w)
    sel = t >= 10.0
    rng = np.random.default_rng(seed)
    return fj.Record(
        t=t[sel] - 10.0, w=w[sel] + noise * rng.standard_normal(sel.sum()), U=U, name=f"u{U:.3f}"
    )


def start(model, g, b):
    return eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g, b))


@pytest.fixture(scope="module")
def clean(model, table):
    return synth(model, table, 0.63)


@pytest.mark.parametrize("g0,b0", [(1.5 * GAMMA, 0.5 * BETA), (0.5 * GAMMA, 1.08 * BETA)])
def test_noise_free_recovery_within_1_percent(model, table, clean, g0, b0):
    """From 50 % off in gamma and beta anywhere from half the true value to just below
    static divergence (beta_div = 3.40 = 1.09 beta here)."""
    res = fj.calibrate(start(model, g0, b0), clean, table=table, progress=False, uncertainty=False)
    assert res.parameters["gamma"] == pytest.approx(GAMMA, rel=0.01)
    assert res.parameters["beta"] == pytest.approx(BETA, rel=0.01)
    assert res.loss_final < 1e-4 * res.loss_initial


def test_divergent_start_recovers_never_nan(model, table, clean):
    res = fj.calibrate(
        start(model, GAMMA, 1.2 * BETA), clean, table=table, progress=False, uncertainty=False
    )
    assert "beyond static divergence" in res.message
    assert np.isfinite(res.loss_final)
    assert res.parameters["beta"] == pytest.approx(BETA, rel=0.01)


def test_noisy_camera_record_within_5_percent(model, table):
    rec = synth(model, table, 0.63, fs=30.0, noise=2e-4, seed=3)
    res = fj.calibrate(start(model, 1.5 * GAMMA, 0.5 * BETA), rec, table=table, progress=False)
    assert res.parameters["gamma"] == pytest.approx(GAMMA, rel=0.05)
    assert res.parameters["beta"] == pytest.approx(BETA, rel=0.05)
    assert all(np.isfinite(v) and v > 0 for v in res.uncertainty.values())


def test_reconstructed_record_frequency_and_amplitude(model, table, tmp_path):
    t, w = fj.reconstructed_record()
    rec = fj.Record(t=t, w=w, U=0.63, name="fig4")
    res = fj.calibrate(start(model, 1.5 * GAMMA, 0.5 * BETA), rec, table=table, progress=False)
    r = res.records[0]
    assert r["frequency_error"] < 1e-3 and r["amplitude_error"] < 0.02
    p = tmp_path / "c.json"
    res.save(p)
    back = fj.CalibrationResult.load(p)
    assert back.parameters == res.parameters and back.records == res.records
    assert float(back.model.effect("fluid_beam_position").beta) == pytest.approx(
        res.parameters["beta"]
    )


def test_m_and_beta_correlated_on_one_record_separated_by_several(model, table):
    recs = [synth(model, table, U) for U in (0.58, 0.61, 0.63)]
    m_start = eqx.tree_at(lambda h: h.vi.m, model, model.vi.m * 1.01)
    one = fj.calibrate(m_start, recs[-1], free=("m", "beta"), table=table, progress=False)
    many = fj.calibrate(
        m_start, fj.Campaign("three", tuple(recs)), free=("m", "beta"), table=table, progress=False
    )
    rho_one = one.correlation["matrix"][0][1]
    rho_many = many.correlation["matrix"][0][1]
    assert abs(rho_one) > 0.99
    assert abs(rho_many) < abs(rho_one)
    assert many.uncertainty["m"] < 0.5 * one.uncertainty["m"]
    assert many.parameters["m"] == pytest.approx(float(model.vi.m), rel=2e-3)
    assert many.parameters["beta"] == pytest.approx(BETA, rel=5e-3)


def test_table_correction_closes_a_lift_error(model, table):
    """Data from a table with 10 % more lift; a corrected table closes most of the gap."""
    strong = fj.ForceTable(table.U, table.alpha, table.F_D, 1.1 * table.F_L)
    rec = synth(model, strong, 0.63)
    res = fj.calibrate(
        model,
        rec,
        free=("table",),
        table=table,
        progress=False,
        uncertainty=False,
        table_reg=(1e-4, 1e-6),
    )
    assert res.loss_final < 0.05 * res.loss_initial
    fitted = res.force_table()
    assert np.all(np.asarray(fitted.F_L)[:, 0] == np.asarray(table.F_L)[:, 0])  # symmetry


def test_loss_gradient_matches_finite_differences(model, table, clean):
    """The calibration objective's reverse-mode gradient, in optimiser coordinates."""
    from feh_jax import _calibrate as C
    from feh_jax._coordinates import chart

    settings, sim = fj.LossSettings(), fj.SimSettings()
    # gamma = 0 + GAMMA x: the chart of the model's gamma (scale |GAMMA|), started at zero.
    ch = chart(model, ["effects.fluid_beam_velocity.gamma"])
    assert float(ch.scale[0]) == GAMMA
    ch = eqx.tree_at(lambda c: c.v0, ch, jax.numpy.zeros(1))
    ts, mask = sim.times()
    prob = C._Objective(
        model=model,
        table=table,
        U=jax.numpy.asarray([0.63]),
        rho_f=jax.numpy.asarray([1000.0]),
        w0=jax.numpy.asarray([8.9e-3]),
        targets=C.stack_targets([fj.make_target(clean, settings)]),
        ts=ts,
        mask=mask,
        chart=ch,
        settings=settings,
        sim=sim,
        free=("gamma",),
        table_reg=(0.0, 0.0),
    )
    f = eqx.filter_jit(lambda p, x: p.loss({"gamma": x}))
    g = eqx.filter_jit(jax.grad(lambda x, p: p.loss({"gamma": x})))(1.3, prob)
    h = 1e-7
    fd = (f(prob, 1.3 + h) - f(prob, 1.3 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-4)


def test_calibrate_errors(model, clean):
    with pytest.raises(ValueError, match="cannot calibrate"):
        fj.calibrate(model, clean, free=("colour",))
    with pytest.raises(ValueError, match="lacks"):
        fj.calibrate(model, clean, free=("k3",))
    with pytest.raises(ValueError, match="at least one"):
        fj.calibrate(model, clean, free=())


def test_right_model_is_explained_and_recovered(model, table):
    """Noisy records of the right model (0.1 mm, two speeds, 40 s each) from a start
    off in gamma and beta. The fit explains the data (the loss is weighted by the features'
    noise and its targets are the features of windows of the simulation's length, so its
    optimum is the one the adequacy test checks), the frequencies meet the records within
    a few 1e-6, and gamma and beta are found within 3 of their uninflated deviations. Before,
    the equal weights traded the amplitude's noise into the frequency (on 30-s records of the same
    speeds: 4e-4 and 1.3e-3 off, 49 and 99 sigma of the window scatter) and inflated the
    deviations 78 times."""
    camp = fj.synthetic_campaign(model, table, [0.6, 0.63], T=40.0, noise=1e-4, seed=1)
    res = fj.calibrate(start(model, 1.3 * GAMMA, 0.9 * BETA), camp, table=table, progress=False)
    assert res.adequacy["explained"] is True, res.message
    assert res.uncertainty_inflation < 2.0
    assert max(r["frequency_error"] for r in res.records) < 3e-5
    for k, truth in (("gamma", GAMMA), ("beta", BETA)):
        sigma = res.uncertainty[k] / res.sigma_inflation[k]  # the Gauss-Newton sigma
        assert abs(res.parameters[k] - truth) < 3 * sigma, (k, res.parameters[k], sigma)


def test_first_order_optimizers_lower_the_loss_and_report(model, table, clean):
    """The optax path (feh_jax._first_order): Adam lowers the loss from a start 20 % off in
    gamma, keeps its best point and reports a not-converged stop; a bad name is refused."""
    m0 = start(model, 1.2 * GAMMA, BETA)
    res = fj.calibrate(
        m0,
        clean,
        table=table,
        free=("gamma",),
        optimizer="adam",
        learning_rate=0.05,
        max_iter=4,
        progress=False,
        uncertainty=False,
    )
    assert res.loss_final <= res.loss_initial and res.loss_final == min(res.history)
    assert not res.converged and 1 <= res.iterations <= 4
    with pytest.raises(ValueError, match="optimizer must be"):
        fj.calibrate(m0, clean, table=table, free=("gamma",), optimizer="sgd", progress=False)
