"""The signature of the discrepancy workflow against closed forms: a sine's frequency and
amplitude, known harmonic ratios, the white-noise variance, line detection at its
false-alarm rate, the shedding-start rule, and a gradient against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj
from feh_jax._diagnose import _shedding_starts
from feh_jax._signatures import noise_variance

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


def test_shedding_starts_read_combination_tones(model):
    """Lines at the tones |f_v - k f_0| only (no line at f_v itself) still give St."""
    St, D = 0.3, float(model.vi.D)
    U = np.array([0.55, 0.59, 0.63])
    f0 = np.array([8.8, 6.7, 3.7])
    found = [
        [{"frequency_Hz": abs(St * u / D - k * f), "amplitude_m": 1e-4}]
        for u, f, k in zip(U, f0, (1, 1, 2), strict=True)
    ]
    starts = _shedding_starts(model, found, U, f0)
    assert starts[0]["St"] == pytest.approx(St, rel=0.01)
    assert starts[0]["support"][0] == 3
    assert _shedding_starts(model, [[], [], []], U, f0) == []


def test_signature_gradient_against_finite_differences():
    def f(freq):
        w = 5e-3 * jnp.sin(2 * jnp.pi * freq * t) + 1e-3 * jnp.sin(4 * jnp.pi * freq * t)
        return fj.signature(t, w, jnp.array([7.0]), 5e-3)

    g = jax.jacfwd(f)(3.6)
    h = 1e-6
    fd = (f(3.6 + h) - f(3.6 - h)) / (2 * h)
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-4, atol=1e-6)
