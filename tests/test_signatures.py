"""The signature of the discrepancy workflow against closed forms: a sine's frequency and
amplitude, known harmonic ratios, the white-noise variance, line detection at its
false-alarm rate, the shedding-start rule, and a gradient against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj
from feh_jax._diagnosis.line_starts import line_frequency
from feh_jax._diagnosis.propose import shedding_starts
from feh_jax._spectra import noise_variance

T, FS = 20.0, 60.0
t = np.arange(int(T * FS)) / FS


def test_sine_frequency_amplitude_and_harmonic_ratios():
    a1, a2, a3, f = 8e-3, 0.8e-3, 0.4e-3, 3.6
    w = a1 * np.sin(2 * np.pi * f * t) + a2 * np.sin(4 * np.pi * f * t + 0.3)
    w = w + a3 * np.sin(6 * np.pi * f * t + 1.0) + 1e-3
    s = np.asarray(fj.signature(t, w, jnp.zeros(0), a1))
    # The mean of the sharpened (|X|^4) spectrum: the harmonics weigh (a_k/a_1)^4.
    r2, r3 = (a2 / a1) ** 4, (a3 / a1) ** 4
    assert np.exp(s[0]) == pytest.approx(f * (1 + 2 * r2 + 3 * r3) / (1 + r2 + r3), rel=2e-5)
    assert np.exp(s[1]) == pytest.approx(np.sqrt(a1**2 + a2**2 + a3**2), rel=1e-3)
    assert s[2] == pytest.approx(1e-3 / a1, rel=1e-3)
    assert s[3] == pytest.approx((a2 / a1) ** 2, rel=1e-2)  # power ratios
    assert s[4] == pytest.approx((a3 / a1) ** 2, rel=1e-2)


def test_noise_variance_and_unbiased_harmonics():
    rng = np.random.default_rng(0)
    sig = 3e-4
    w = 8e-3 * np.sin(2 * np.pi * 3.6 * t) + 1e-3 * np.sin(2 * np.pi * 11.8 * t)
    w = w + sig * rng.standard_normal(len(t))
    assert np.sqrt(noise_variance(t, w)) == pytest.approx(sig, rel=0.1)
    # With the noise power removed, a sine's harmonic ratios scatter about zero.
    h2, raw = [], []
    for seed in range(20):
        noise = sig * np.random.default_rng(seed).standard_normal(len(t))
        wn = 8e-3 * np.sin(2 * np.pi * 3.6 * t) + noise
        h2.append(float(fj.signature(t, wn, jnp.zeros(0), 8e-3, noise_var=sig**2)[3]))
        raw.append(float(fj.signature(t, wn, jnp.zeros(0), 8e-3)[3]))
    err = np.std(h2) / np.sqrt(len(h2))
    assert abs(np.mean(h2)) < 3 * err  # corrected: unbiased
    # Uncorrected, biased by the noise power over the line power, 4 s^2 sum(h^2)/(a sum h)^2.
    hann = np.hanning(len(t))  # the signature's window differs from it by O(1/N)
    bias = 4 * sig**2 * np.sum(hann**2) / (8e-3 * np.sum(hann)) ** 2
    assert np.mean(raw) == pytest.approx(bias, abs=3 * np.std(raw) / np.sqrt(len(raw)))


def test_extra_lines_finds_a_line_and_no_false_ones():
    rng = np.random.default_rng(1)
    base = 8e-3 * np.sin(2 * np.pi * 3.6 * t) + 0.4e-3 * np.sin(2 * np.pi * 10.8 * t)
    false = sum(
        len(fj.extra_lines(t, base + 2e-4 * rng.standard_normal(len(t)), 3.6)) for _ in range(30)
    )
    assert false <= 3  # 1 % false-alarm rate per record, harmonics excluded
    w = base + 0.5e-3 * np.sin(2 * np.pi * 11.8 * t) + 2e-4 * rng.standard_normal(len(t))
    lines = fj.extra_lines(t, w, 3.6)
    assert lines and lines[0]["frequency_Hz"] == pytest.approx(11.8, abs=0.05)
    assert lines[0]["amplitude_m"] == pytest.approx(0.5e-3, rel=0.15)


def test_extra_lines_are_read_between_the_bins():
    """A line half-way between two FFT bins is read at the maximum of the windowed spectrum:
    within a few mHz (the FFT bin alone is 1/(2T) off) and its amplitude within a few % (the
    bin alone loses 15 % to the Hann window's scalloping)."""
    rng = np.random.default_rng(2)
    df = 1.0 / (t[-1] - t[0] + 1.0 / FS)
    f1 = (round(11.8 / df) + 0.5) * df
    w = 8e-3 * np.sin(2 * np.pi * 3.6 * t) + 0.5e-3 * np.sin(2 * np.pi * f1 * t + 1.0)
    lines = fj.extra_lines(t, w + 2e-4 * rng.standard_normal(len(t)), 3.6)
    assert lines[0]["frequency_Hz"] == pytest.approx(f1, abs=0.05 * df)
    assert lines[0]["amplitude_m"] == pytest.approx(0.5e-3, rel=0.05)


def test_shedding_starts_read_combination_tones(model):
    """Lines at the tones |f_v - k f_0| only (no line at f_v itself) still give St."""
    St, D = 0.3, float(model.vi.D)
    U = np.array([0.55, 0.59, 0.63])
    f0 = np.array([8.8, 6.7, 3.7])
    found = [
        [{"frequency_Hz": abs(St * u / D - k * f), "amplitude_m": 1e-4}]
        for u, f, k in zip(U, f0, (1, 1, 2), strict=True)
    ]
    starts = shedding_starts(model, found, U, f0)
    assert starts[0]["St"] == pytest.approx(St, rel=0.01)
    assert starts[0]["support"][0] == 3
    assert shedding_starts(model, [[], [], []], U, f0) == []


def test_signature_gradient_against_finite_differences():
    def f(freq):
        w = 5e-3 * jnp.sin(2 * jnp.pi * freq * t) + 1e-3 * jnp.sin(4 * jnp.pi * freq * t)
        return fj.signature(t, w, jnp.array([7.0]), 5e-3)

    g = jax.jacfwd(f)(3.6)
    h = 1e-6
    fd = (f(3.6 + h) - f(3.6 - h)) / (2 * h)
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-4, atol=1e-6)


def test_noise_scatter_of_the_power_ratios_is_the_scatter_of_noisy_windows():
    """The noise's share of the scatter of the power ratios, from the noise variance alone,
    against their scatter over many noisy windows. Where the record holds nothing (h2, h3:
    a ratio near zero, exponential in the power) z = (ratio - mean) / noise_scatter has unit
    variance; at a line, 1 + 2|S|^2/N (Var|S + Z|^2 = N^2 + 2|S|^2 N), so the floor is a lower
    bound there. A 3-window estimate gives neither: it was a fifteenth of the floor in a
    proof case, where a harmonic that the records do not carry counted at 8 sigma."""
    from feh_jax._signatures import noise_scatter

    sig, n_win, T_win = 3e-4, 3, 6.0
    tt = np.arange(int(n_win * T_win * FS) + 1) / FS
    clean = 3.5e-3 * np.sin(2 * np.pi * 8.7 * tt) + 2e-4 * np.sin(2 * np.pi * 11.0 * tt + 0.4)
    lines = jnp.asarray([11.0])
    n = int(round(T_win * FS))
    one = jax.jit(
        jax.vmap(lambda w: fj.signature(jnp.asarray(tt[:n]), w, lines, 3.5e-3, noise_var=sig**2))
    )
    windows, floors = [], []
    for seed in range(60):
        w = clean + sig * np.random.default_rng(seed).standard_normal(len(tt))
        floors.append(noise_scatter(fj.Record(t=tt, w=w, U=0.6), lines, 3.5e-3, T_win)[3:])
        windows.append(np.asarray(one(jnp.asarray(w[: n_win * n].reshape(n_win, n))))[:, 3:])
    windows, q = np.concatenate(windows), np.mean(floors, axis=0)
    z = (windows - windows.mean(axis=0)) / q
    # 180 windows: the variance of z is known to about 20 % (the ratios are exponential).
    expected = np.array([1.0, 1.0, 1.0 + 2.0 * windows[:, 2].mean() / q[2]])
    assert expected[2] > 10
    assert np.var(z, axis=0) == pytest.approx(expected, rel=0.3)
    # h2 and h3 are pure noise: the noise-corrected ratios are unbiased.
    assert np.all(np.abs(windows.mean(axis=0)[:2]) < 3 * q[:2] / np.sqrt(180))


def test_noise_scatter_of_frequency_amplitude_offset_is_the_scatter_of_noisy_windows():
    """The delta-method floor of a window's log frequency, log amplitude and offset against
    their scatter over 60 noise realisations of four 6-s windows (4.5 mm at 3.6 Hz with a
    2nd harmonic and a 0.3 mm offset, 0.2 mm of noise): within 15 % (240 windows resolve a
    standard deviation to 5 %). Each window position's mean over the seeds is taken out,
    since the leakage differs from window to window without noise. Before this floor, a
    true model's offset had been judged against the scatter of two windows, 50 times below
    this one (issue 20)."""
    from feh_jax._signatures import noise_scatter

    sig, n_win, T_win = 2e-4, 4, 6.0
    tt = np.arange(int(n_win * T_win * FS) + 1) / FS
    clean = 4.5e-3 * np.sin(2 * np.pi * 3.6 * tt) + 4e-4 * np.sin(4 * np.pi * 3.6 * tt) + 3e-4
    n = int(round(T_win * FS))
    lines = jnp.zeros(0)
    one = jax.jit(jax.vmap(lambda w: fj.signature(jnp.asarray(tt[:n]), w, lines, 4.5e-3)[:3]))
    feats, floors = [], []
    for seed in range(60):
        w = clean + sig * np.random.default_rng(seed).standard_normal(len(tt))
        floors.append(noise_scatter(fj.Record(t=tt, w=w, U=0.6), lines, 4.5e-3, T_win)[:3])
        feats.append(np.asarray(one(jnp.asarray(w[: n_win * n].reshape(n_win, n)))))
    feats = np.array(feats)  # (seed, window, feature)
    dev = (feats - feats.mean(axis=0)).reshape(-1, 3)
    mc = np.sqrt(np.sum(dev**2, axis=0) / (dev.shape[0] - n_win))
    assert np.mean(floors, axis=0) == pytest.approx(mc, rel=0.15)


def test_line_frequency_pools_the_records_and_its_sigma_is_the_cramer_rao_spread():
    """A forcing line read from three 20-s records in 0.2 mm noise, 150 times: the pooled
    frequency is unbiased, and its sigma matches the estimates' spread (a closed form, the
    Cramer-Rao bound of a sinusoid's frequency, checked by Monte Carlo), so z has unit
    spread; a line seen in one record only is not measured."""
    rng = np.random.default_rng(5)
    tt = np.arange(0, 20.0, 1 / 60.0)
    amps, f = (2.5e-4, 5e-4, 4.5e-4), 5.0
    z, est = [], []
    for _ in range(150):
        recs = [
            fj.Record(
                tt,
                8e-3 * np.sin(2 * np.pi * f0 * tt)
                + a * np.sin(2 * np.pi * f * tt + p)
                + 2e-4 * rng.standard_normal(tt.size),
                U=0.6,
            )  # fmt: skip
            for a, f0, p in zip(amps, (8.8, 6.7, 3.7), rng.uniform(0, 6, 3), strict=True)
        ]
        found = [
            fj.extra_lines(*r.steady(), f0) for r, f0 in zip(recs, (8.8, 6.7, 3.7), strict=True)
        ]
        m, s = line_frequency(found, recs, 5.01)
        z.append((m - f) / s)
        est.append(m)
    assert abs(np.mean(est) - f) < 3 * np.std(est) / np.sqrt(len(est))
    print("sd of z", np.std(z))
    assert 0.8 < np.std(z) < 1.25, np.std(z)
    assert line_frequency([found[0], [], []], recs, 5.0) is None
    # Records whose lines disagree beyond their noise: sigma is inflated to their spread.
    apart = [[{**ln, "frequency_Hz": ln["frequency_Hz"] + d} for ln in ls]
             for ls, d in zip(found, (0.0, 0.02, -0.02), strict=True)]  # fmt: skip
    m2, s2 = line_frequency(apart, recs, 5.01)
    assert s2 > 10 * s and s2 > 0.5 * 0.02 / np.sqrt(3), (s, s2)
