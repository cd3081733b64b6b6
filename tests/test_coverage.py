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
from feh_jax._sigma import combined_sigma, numerical_shift, white_noise_sd

SEEDS = 12
J = np.array([[1.0, 0.2], [0.3, 2.0], [0.5, -0.4], [1.0, 1.0]])
D = np.array([[2.0, 0.0], [0.5, 1.0]])


def test_inflation_rule_on_a_constructed_fit():
    """A fit with chi2/dof = 4 gets its sigma doubled; chi2/dof below 1 never shrinks it."""
    _, gn = gauss_newton_cov(J, D)
    z = np.full(8, 2.0)  # chi2 = 32 on 8 - 0 dof: reduced chi2 4
    bad = adequacy(z, ["f"] * 8, ["r"] * 8, 0)
    assert bad.reduced_chi2 == pytest.approx(4.0)
    unc = parameter_uncertainty(J, D, ["a", "b"], {"a": 1.0, "b": 1.0}, [1.0, 1.0], bad)
    assert [unc[0][k] for k in "ab"] == pytest.approx(2 * gn)
    assert [unc[4]["sigma_inflation"][k] for k in "ab"] == pytest.approx([2.0, 2.0])
    good = adequacy(np.full(8, 0.1), ["f"] * 8, ["r"] * 8, 0)
    assert combined_sigma(J, D, good.inflation)[1] == pytest.approx(gn)


def test_step_halving_shift_is_added_in_quadrature():
    """The shift the finer simulation's residuals imply, D (J^TJ)^-1 J^T e, is what a refit
    on them would move, and it enters the variance as its square."""
    e = np.array([0.3, -0.1, 0.2, 0.05])
    delta = numerical_shift(J, e)
    refit = np.linalg.lstsq(J, -e, rcond=None)[0]  # the optimum of r + e, from r = 0
    assert delta == pytest.approx(refit)
    cov_gn, _ = gauss_newton_cov(J, D)
    cov, std, shift = combined_sigma(J, D, 1.5, delta)
    assert shift == pytest.approx(D @ delta)
    assert cov == pytest.approx(2.25 * cov_gn + np.outer(shift, shift))
    assert np.all(std >= 1.5 * np.sqrt(np.diag(cov_gn)))


def test_sandwich_never_below_gauss_newton():
    """Rows noisier than they were whitened by (rho > 1) widen sigma; rho = 3 everywhere
    triples it, and rho < 1 is taken as 1 (never below the Gauss-Newton sigma). The Birge
    ratio and the sandwich are two estimates of one noise: the larger is kept, not both."""
    _, gn = gauss_newton_cov(J, D)
    assert combined_sigma(J, D, rho=np.full(4, 3.0))[1] == pytest.approx(3 * gn)
    assert combined_sigma(J, D, 2.0, rho=np.full(4, 3.0))[1] == pytest.approx(3 * gn)
    assert combined_sigma(J, D, 4.0, rho=np.full(4, 3.0))[1] == pytest.approx(4 * gn)
    assert combined_sigma(J, D, rho=np.full(4, 0.2))[1] == pytest.approx(gn)
    one = combined_sigma(J, D, rho=np.array([1.0, 1.0, 1.0, 4.0]))[1]
    assert np.all(one > gn)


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
    noise): the first SEEDS = 12 campaigns of `benchmarks/coverage.py`. Over its 50 seeds
    the reported 2-sigma interval covered the truth in 86 %, the old rule (Gauss-Newton
    times the adequacy's sqrt(chi2/dof)) in 18 %. Binomially, with 12 seeds at least 9 are
    inside with probability 0.93 at a true coverage of 86 % (0.97 at 90 %, 0.998 at 95 %;
    0.49 at 70 %, 3e-5 at 18 %); so the test asserts >= 9 of 12, and that the old rule
    covers fewer. The upper end of the 90-98 % band needs the benchmark's 50 seeds: 12 of
    12 has probability 0.54 at 95 %."""
    bench = _benchmark()
    case = bench.cases(fj.default_model())["user_friction"]
    rows = [bench.one(case, table, seed, T=20.0, noise=2e-4)[0] for seed in range(SEEDS)]
    cov = bench.coverage(rows, case[4])["F_c"]
    assert cov["coverage_2sigma"] * SEEDS >= SEEDS - 3 - 1e-9, cov
    assert cov["coverage_2sigma_old_rule"] < cov["coverage_2sigma"], cov
