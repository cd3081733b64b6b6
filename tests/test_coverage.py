"""The reported uncertainty covers the truth (issue 20, item 5): the rule of
`feh_jax._sigma` on constructed cases, and a reduced version of `benchmarks/coverage.py`."""

import importlib.util
import pathlib
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj
from feh_jax._adequacy import adequacy
from feh_jax._calibration_report import parameter_uncertainty
from feh_jax._fit import gauss_newton_cov
from feh_jax._loss import LossSettings, _window_features
from feh_jax._sigma import combined_sigma, numerical_shift, richardson, white_noise_sd

SEEDS = 8
J = np.array([[1.0, 0.2], [0.3, 2.0], [0.5, -0.4], [1.0, 1.0]])
D = np.array([[2.0, 0.0], [0.5, 1.0]])


def test_inflation_rule_on_a_constructed_fit():
    """A fit the adequacy test refuses (chi2/dof = 4) gets its sigma doubled; one it
    accepts is not inflated, and chi2/dof below 1 never shrinks the sigma."""
    _, gn = gauss_newton_cov(J, D)
    z = np.full(8, 2.0)  # chi2 = 32 on 8 - 0 dof: reduced chi2 4
    bad = adequacy(z, ["f"] * 8, ["r"] * 8, 0)
    assert bad.reduced_chi2 == pytest.approx(4.0) and not bad.explained
    unc = parameter_uncertainty(J, D, ["a", "b"], {"a": 1.0, "b": 1.0}, [1.0, 1.0], bad)
    assert [unc[0][k] for k in "ab"] == pytest.approx(2 * gn)
    assert [unc[4]["sigma_inflation"][k] for k in "ab"] == pytest.approx([2.0, 2.0])
    good = adequacy(np.full(8, 0.1), ["f"] * 8, ["r"] * 8, 0)
    unc = parameter_uncertainty(J, D, ["a", "b"], {"a": 1.0, "b": 1.0}, [1.0, 1.0], good)
    assert [unc[0][k] for k in "ab"] == pytest.approx(gn)
    slightly = adequacy(np.full(8, 1.1), ["f"] * 8, ["r"] * 8, 0)  # chi2/dof 1.21, p 0.19
    assert slightly.explained
    unc = parameter_uncertainty(J, D, ["a", "b"], {"a": 1.0, "b": 1.0}, [1.0, 1.0], slightly)
    assert [unc[0][k] for k in "ab"] == pytest.approx(gn)  # explained: not inflated


def test_richardson_extrapolates_the_step_error():
    """x(dt) = x0 + C dt^p: from the shifts to dt/2 and dt/4 the extrapolation finds the
    shift to dt -> 0 for p = 1 (kinked dynamics) and p = 5 (Tsit5, smooth), its remaining
    sd is the extrapolated part; halvings that do not converge give the last shift with
    both shifts' sizes as sd."""
    for p in (1.0, 5.0):
        x = lambda h, p=p: 3.0 * h**p  # x0 = 0, dt = 1
        d1, d2 = x(0.5) - x(1.0), x(0.25) - x(1.0)
        bias, sd, q = richardson([d1], [d2])
        assert bias == pytest.approx([-x(1.0)]) and q == pytest.approx([2**-p])
        assert sd == pytest.approx([abs(bias[0] - d2)])
    bias, sd, _ = richardson([1.0, 0.0], [-1.5, 0.0])  # q = -2.5: no order observed
    assert bias == pytest.approx([-1.5, 0.0]) and sd == pytest.approx([2.5, 0.0])


def test_numerical_error_enters_in_quadrature_and_sandwich_is_the_noise():
    """The numerical sd left after the bias correction enters the variance as its square;
    the sandwich with the whitened rows' true covariance R is the covariance of the
    weighted fit: R = 9 I triples the Gauss-Newton sigma, R = 0.04 I gives a fifth of it
    (no floor: whitening deviations too large give a sigma too large), and a correlated R
    is the exact (J^TJ)^-1 J^T R J (J^TJ)^-1."""
    cov_gn, gn = gauss_newton_cov(J, D)
    num = np.array([0.3, -0.1])
    cov, std, parts = combined_sigma(J, D, 1.0, np.array([1.0, -1.0]), None, np.abs(num))
    assert cov == pytest.approx(cov_gn + np.outer(num, num))
    assert parts["numerical"] == pytest.approx(num)
    assert combined_sigma(J, D, noise=9 * np.eye(4))[1] == pytest.approx(3 * gn)
    assert combined_sigma(J, D, noise=0.04 * np.eye(4))[1] == pytest.approx(0.2 * gn)
    assert combined_sigma(J, D, 4.0, noise=0.04 * np.eye(4))[1] == pytest.approx(4 * gn)
    A = np.random.default_rng(1).standard_normal((4, 4))
    R = A @ A.T
    H = np.linalg.inv(J.T @ J)
    exact = D @ H @ J.T @ R @ J @ H @ D.T
    assert combined_sigma(J, D, noise=R)[0] == pytest.approx(exact)
    e = np.array([0.3, -0.1, 0.2, 0.05])
    refit = np.linalg.lstsq(J, -e, rcond=None)[0]  # the optimum of r + e, from r = 0
    assert numerical_shift(J, e) == pytest.approx(refit)


def test_white_noise_sd_matches_the_scatter_over_realisations():
    """The delta-method deviation of a target's log frequency and log amplitude against the
    scatter of the same features over 200 noise realisations of a 10-s window (4.5 mm at
    3.6 Hz, 0.2 mm of noise, 60 frames/s; a coarse grid of 256 frequencies, for speed):
    within 15 % (the noise variance of one record and the 200 samples each resolve 5 %)."""
    settings = LossSettings(n_freq=256)
    t = np.arange(600) / 60.0
    clean = 4.5e-3 * np.sin(2 * np.pi * 3.6 * t + 0.3) + 4e-4 * np.sin(2 * np.pi * 7.2 * t)
    rng = np.random.default_rng(0)
    noisy = clean + 2e-4 * rng.standard_normal((200, t.size))
    f = _window_features(jnp.asarray(np.broadcast_to(t, noisy.shape)), jnp.asarray(noisy), settings)
    mc = [np.std(np.log(np.asarray(f["mean_freq"]))), np.std(np.log(np.asarray(f["amplitude"])))]
    rec = fj.Record(t=t, w=noisy[0], U=0.6, name="one")
    assert white_noise_sd(rec, settings, window=10.0) == pytest.approx(mc, rel=0.15)


def _benchmark():
    """`benchmarks/coverage.py` as a module: the test runs its cases, not a copy."""
    path = pathlib.Path(__file__).parents[1] / "benchmarks" / "coverage.py"
    spec = importlib.util.spec_from_file_location("coverage_benchmark", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses (the effect class) look their module up
    spec.loader.exec_module(mod)
    return mod


def test_user_friction_sigma_covers_the_truth(table):
    """The user's case of issue 20 (dry friction F_c = 2e-3 N hidden, 3 speeds, 0.2 mm
    noise): the first SEEDS = 8 campaigns of `benchmarks/coverage.py`. Over its 50 seeds
    (on de9a817) the reported 2-sigma interval covered the truth in 92 %, the old rule
    (Gauss-Newton times the adequacy's sqrt(chi2/dof)) in 28 %; the first 8 gave 7 of 8.
    Binomially, at least 6 of 8 are inside with probability 0.98 at a true coverage of
    92 % (0.91 at 86 %, the rule of de9b9f0; 0.008 at 28 %); so the test asserts >= 6 of 8,
    and that the old rule covers fewer. The 90-98 % band itself needs the benchmark's 50
    seeds."""
    bench = _benchmark()
    case = bench.cases(fj.default_model())["user_friction"]
    rows = [bench.one(case, table, seed, T=20.0, noise=2e-4)[0] for seed in range(SEEDS)]
    cov = bench.coverage(rows, case[4])["F_c"]
    assert cov["coverage_2sigma"] * SEEDS >= SEEDS - 2 - 1e-9, cov
    assert cov["coverage_2sigma_old_rule"] < cov["coverage_2sigma"], cov


def test_diagnose_reports_the_sigma_of_calibrate(table):
    """diagnose and calibrate report sigma by one rule (`feh_jax._sigma.reported_sigma`):
    on a hidden lift offset (F_0 = 2e-3 N, 3 speeds, 0.2 mm noise, seed 4) diagnose names
    it, and its final sigma of F_0 matches calibrate's sandwich sigma for the same
    parameters (gamma, beta, F_0) from diagnose's model within 25 % (measured on ac5720f:
    2.96e-5 against 2.73e-5 N, 8 %; the two fit different features, 6-s against 10-s
    windows). Before, diagnose reported Gauss-Newton x Birge sigma, whitened by the scatter
    over three windows."""
    model = fj.default_model()
    truth = model.with_effect(fj.LiftOffset(F_0=2e-3))
    camp = fj.synthetic_campaign(
        truth, table, (0.55, 0.59, 0.63), T=20.0, fs=60.0, noise=2e-4, seed=4
    )
    fast = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=2)
    d = fj.diagnose(model, camp, table, settings=fast, progress=False, free=["gamma", "beta"])
    assert d.named_effects == ["lift_offset"] and d.adequacy["explained"]
    s_diag = d.steps[0]["uncertainty_final"]["F_0"]
    res = fj.calibrate(
        d.model, camp, table=table, free=("gamma", "beta", "F_0"), progress=False, max_iter=3
    )
    s_cal = res.sigma_parts["F_0"]["sandwich"]
    assert s_diag == pytest.approx(s_cal, rel=0.25), (s_diag, s_cal, res.adequacy["verdict"])


def test_true_model_is_not_called_a_misfit(table):
    """The adequacy test on campaigns of the true model (gamma_beta of
    `benchmarks/coverage.py`, seeds 40 and 44: two 20-s records, two windows each). Without
    a noise floor for the frequency, amplitude and offset, it judged them against the
    scatter of two windows: seed 44 gave chi2 2159 on 8 (the offset 50 times below its
    noise's scatter), seed 40 chi2/dof 4.5, and their sigma was Birge-inflated 16 and 2.1
    times. With the delta-method floor (`fj.noise_scatter`) both are explained (chi2/dof
    0.32 and 0.30 on this commit) and not inflated."""
    bench = _benchmark()
    case = bench.cases(fj.default_model())["gamma_beta"]
    for seed in (40, 44):
        _, info = bench.one(case, table, seed, T=20.0, noise=2e-4)
        assert info["explained"] and info["inflation"] == 1.0, (seed, info)
        assert info["reduced_chi2"] < 2.0, (seed, info)
