"""The spectral loss: smooth in frequency, amplitude-sensitive, phase-invariant, and
independent of record length and sampling rate."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj

S = fj.LossSettings()


def _feats(f, a=0.0089, phase=0.0, T=10.0, fs=50.0, offset=0.0):
    t = jnp.arange(int(T * fs)) / fs
    return fj.spectral_features(t, offset + a * jnp.sin(2 * jnp.pi * f * t + phase), S)


def _target(f=3.6, a=0.0089, T=45.0, fs=60.0, noise=0.0):
    t = np.arange(int(T * fs)) / fs
    w = a * np.sin(2 * np.pi * f * t) + noise * np.random.default_rng(0).standard_normal(t.size)
    return fj.make_target(fj.Record(t=t, w=w, U=0.63), S)


def test_quadratic_in_frequency_far_from_the_peak():
    tg = _target()
    for df in (0.05, 0.5, 2.0, 6.0):  # far beyond a peak width (~0.2 Hz)
        loss, terms = fj.spectral_loss(_feats(3.6 + df), tg, S)
        assert float(terms["frequency"]) == pytest.approx((df / 3.6) ** 2, rel=0.05)


def test_smooth_gradient_in_frequency():
    tg = _target()
    g = jax.grad(lambda f: fj.spectral_loss(_feats(f), tg, S)[0])
    for f in (3.0, 3.55, 3.65, 4.5, 8.0):
        expected = 2 * (f - 3.6) / 3.6**2
        assert float(g(f)) == pytest.approx(expected, rel=0.1, abs=2e-3)


def test_phase_invariance_and_amplitude_sensitivity():
    tg = _target()
    l0 = [float(fj.spectral_loss(_feats(3.6, phase=p), tg, S)[0]) for p in (0.0, 1.0, 2.5)]
    assert max(l0) < 1e-5
    _, terms = fj.spectral_loss(_feats(3.6, a=0.0089 * 1.1), tg, S)
    assert float(terms["amplitude"]) == pytest.approx(np.log(1.1) ** 2, rel=0.05)
    _, terms = fj.spectral_loss(_feats(3.6, offset=0.001), tg, S)
    assert float(terms["offset"]) == pytest.approx((0.001 / 0.0089) ** 2, rel=0.05)


def test_independent_of_length_and_sampling_and_noise():
    ref = _target()
    for T, fs, noise in ((20.0, 30.0, 0.0), (45.0, 120.0, 0.0), (45.0, 30.0, 2e-4)):
        tg = _target(T=T, fs=fs, noise=noise)
        assert float(tg.mean_freq) == pytest.approx(float(ref.mean_freq), rel=2e-4)
        assert float(tg.amplitude) == pytest.approx(float(ref.amplitude), rel=2e-3)


def test_monotone_where_plain_l2_is_rough():
    """The trap of the brief: the |FFT| L2 distance is rough in the frequency (local
    minima between side lobes); this loss rises monotonically away from the target."""
    tg = _target()
    t = jnp.arange(500) / 50.0
    b = jnp.abs(jnp.fft.rfft(0.0089 * jnp.sin(2 * jnp.pi * 3.6 * t)))

    def l2(f):
        return jnp.sum((jnp.abs(jnp.fft.rfft(0.0089 * jnp.sin(2 * jnp.pi * f * t))) - b) ** 2)

    fs = np.linspace(3.8, 8.0, 120)
    plain = np.array([float(l2(f)) for f in fs])
    ours = np.array([float(fj.spectral_loss(_feats(f), tg, S)[0]) for f in fs])
    assert np.sum(np.diff(plain) < 0) > 5  # many descents: local minima everywhere
    assert np.all(np.diff(ours) > 0)
