"""Goodness of fit: chi-square p-values against closed forms and tables, and verdicts."""

import numpy as np
import pytest

import feh_jax as fj
from feh_jax._adequacy import ALPHA, adequacy, chi2_sf, line_pattern


@pytest.mark.parametrize(
    "x,dof,p",
    [
        (3.841458820694124, 1, 0.05),  # the textbook 95 % points (Abramowitz & Stegun 26.8)
        (6.634896601021214, 1, 0.01),
        (13.276704135987622, 4, 0.01),
        (18.307038053275146, 10, 0.05),
        (0.0, 3, 1.0),
    ],
)
def test_chi2_survival_against_tables(x, dof, p):
    assert chi2_sf(x, dof) == pytest.approx(p, rel=1e-9)


def test_chi2_survival_closed_forms():
    x = np.linspace(0.1, 40, 25)
    for xi in x:
        # nu = 2: Q = exp(-x/2); nu = 1: Q = erfc(sqrt(x/2)); nu = 4: (1 + x/2) exp(-x/2).
        assert chi2_sf(xi, 2) == pytest.approx(np.exp(-xi / 2), rel=1e-10)
        assert chi2_sf(xi, 4) == pytest.approx((1 + xi / 2) * np.exp(-xi / 2), rel=1e-10)
    from math import erfc, sqrt

    assert chi2_sf(2.5, 1) == pytest.approx(erfc(sqrt(1.25)), rel=1e-10)
    assert np.isnan(chi2_sf(1.0, 0))


def _labels(n_rec, feats):
    return [f for _ in range(n_rec) for f in feats], [f"r{k}" for k in range(n_rec) for _ in feats]


FEATS = ("log_f", "log_a", "offset", "harmonic_2", "harmonic_3")


def test_a_perfect_fit_is_explained():
    f, r = _labels(3, FEATS)
    a = adequacy(np.zeros(15), f, r, n_params=2)
    assert a.chi2 == 0 and a.dof == 13 and a.p_value == pytest.approx(1.0)
    assert a.explained and a.unexplained == [] and a.inflation == 1.0
    assert a.verdict.startswith("the data are explained")
    assert set(a.to_dict()) == {
        "chi2",
        "dof",
        "p_value",
        "explained",
        "status",
        "features",
        "failed_records",
        "unexplained",
    }
    assert a.status == "explained" and a.to_dict()["features"] == list(FEATS)


def test_noise_alone_is_explained_at_the_stated_rate():
    rng = np.random.default_rng(0)
    f, r = _labels(4, FEATS)
    # Nothing fitted (n_params = 0): chi2 has exactly 20 degrees of freedom.
    passed = [adequacy(rng.normal(size=20), f, r, 0).explained for _ in range(1000)]
    # Under the null the test fails with probability ALPHA: 10 +- 3 of 1000.
    assert abs((1 - np.mean(passed)) - ALPHA) < 4 * np.sqrt(ALPHA * (1 - ALPHA) / 1000)


def test_one_ten_sigma_residual_is_found_and_named():
    rng = np.random.default_rng(1)
    f, r = _labels(4, FEATS)
    z = 0.5 * rng.normal(size=20)
    z[14] = 10.0  # r2, harmonic_3
    a = adequacy(z, f, r, n_params=2)
    assert not a.explained and a.p_value < 1e-10
    assert a.unexplained == [{"record": "r2", "feature": "harmonic_3", "z": 10.0}]
    assert "the library does not explain these data" in a.verdict
    assert "harmonic_3 off in record 'r2' (z = +10)" in a.verdict
    assert a.inflation == pytest.approx(np.sqrt(a.chi2 / 18))


def test_an_offset_in_every_record_is_reported_with_its_sign():
    f, r = _labels(3, FEATS)
    z = np.zeros(15)
    z[[4, 9, 14]] = [-6.0, -7.0, -6.5]
    a = adequacy(z, f, r, n_params=1)
    assert [u["feature"] for u in a.unexplained] == ["harmonic_3"] * 3
    assert "harmonic_3 off in 3 records (z = -7, -6.5, -6, all of one sign)" in a.verdict


def test_untestable_and_bad_inputs():
    a = adequacy([1.0, 2.0], ["a", "b"], ["r", "r"], n_params=2)
    assert a.dof == 0 and not a.explained and "cannot be tested" in a.verdict
    with pytest.raises(ValueError, match="labels"):
        adequacy([1.0, 2.0], ["a"], ["r", "r"], 1)
    with pytest.raises(ValueError, match="non-finite"):
        adequacy([np.nan, 2.0], ["a", "b"], ["r", "r"], 1)


def test_line_pattern_tells_a_fixed_line_from_shedding():
    U = np.array([0.57, 0.63, 0.69])
    fixed = [[{"frequency_Hz": 5.0, "amplitude_m": 1e-4}] for _ in U]
    s = line_pattern(fixed, U)
    assert (
        s == "an extra line at 5 Hz in every record, which does not scale with U as shedding would"
    )
    St, D = 0.2, 0.016
    shed = [[{"frequency_Hz": 11.0, "amplitude_m": 1e-4}, {"frequency_Hz": St * u / D}] for u in U]
    both = line_pattern(shed, U)
    assert both.startswith("an extra line at 11 Hz in every record, which does not scale")
    assert "an extra line at 7.12-8.62 Hz in every record, which scales with U as vortex" in both
    assert line_pattern([[], fixed[1], fixed[2]], U) is None
    assert "at one flow speed" in line_pattern(fixed[:1], U[:1])


def test_line_pattern_on_real_spectra():
    """The pattern from fj.extra_lines on records with a 5-Hz line that the model lacks."""
    rng = np.random.default_rng(3)
    t = np.arange(0, 30, 1 / 60)
    lines, U = [], np.array([0.59, 0.63])
    for _ in U:
        w = 8e-3 * np.sin(2 * np.pi * 3.6 * t) + 5e-4 * np.sin(2 * np.pi * 5.0 * t)
        w = w + 2e-4 * rng.normal(size=t.size)
        lines.append(fj.extra_lines(t, w, 3.6))
    s = line_pattern(lines, U)
    assert s is not None and "at 5 Hz in every record" in s and "does not scale" in s
    a = adequacy(
        [0.1, 9.0, 0.2, 8.0], ["f", "line", "f", "line"], ["a", "a", "b", "b"], 1, patterns=[s]
    )
    assert s in a.verdict


def test_scatter_shrinks_half_way_to_the_pooled_one():
    from feh_jax._adequacy import shrunk_scatter

    sd = np.array([[1.0, 2.0], [3.0, 4.0]])
    pooled = np.mean(sd**2, axis=0)
    assert np.allclose(shrunk_scatter(sd), np.sqrt(0.5 * sd**2 + 0.5 * pooled))
    # Pooled only over the valid records; a feature valid nowhere pools to 1.
    valid = np.array([[True, False], [False, False]])
    assert np.allclose(shrunk_scatter(sd, valid), np.sqrt(0.5 * sd**2 + 0.5 * np.array([1.0, 1.0])))
