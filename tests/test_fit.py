"""The shared fitting pieces on problems with known answers."""

import numpy as np
import pytest

import feh_jax as fj
from feh_jax._fit import chart_kind, gauss_newton_cov, resolve_free


def test_covariance_of_a_straight_line_fit():
    """y = a x + b with white noise sigma: the covariance is sigma^2 (X^T X)^-1, and the
    standard deviation of a is sigma / sqrt(sum (x - mean x)^2) (textbook closed form)."""
    x = np.linspace(0.0, 1.0, 21)
    sigma = 0.1
    X = np.stack([x, np.ones_like(x)], axis=1)
    cov, std = gauss_newton_cov(X / sigma, np.eye(2))
    assert np.allclose(cov, sigma**2 * np.linalg.inv(X.T @ X))
    assert std[0] == pytest.approx(sigma / np.sqrt(np.sum((x - x.mean()) ** 2)))
    # Mapped to c = 2a + b by its Jacobian D = [2, 1]: var(c) = D cov D^T.
    _, s_c = gauss_newton_cov(X / sigma, np.array([[2.0, 1.0]]))
    assert s_c[0] ** 2 == pytest.approx(np.array([2.0, 1.0]) @ cov @ np.array([2.0, 1.0]))
    # A fit worse than the scatter (reduced chi^2 = 4) doubles the deviations; a better one
    # never shrinks them.
    assert gauss_newton_cov(X / sigma, np.eye(2), 4.0 * 19, 19)[1] == pytest.approx(2 * std)
    assert gauss_newton_cov(X / sigma, np.eye(2), 0.5 * 19, 19)[1] == pytest.approx(std)


def test_charts_and_free_parameters(model):
    assert chart_kind(model, "vi.m", 3.8e-3) == "log"
    assert chart_kind(model, "vi.m", 0.0) == "signed"  # no log chart from a zero start
    assert chart_kind(model, "effects.fluid_beam_position.beta", 3.11) == "softening"
    assert resolve_free(model, ["gamma", "vi.m"]) == ["effects.fluid_beam_velocity.gamma", "vi.m"]
    with pytest.raises(ValueError, match="twice"):
        resolve_free(model, ["gamma", "effects.fluid_beam_velocity.gamma"])
    with pytest.raises(ValueError, match="cannot calibrate 'nu'"):
        resolve_free(model, ["nu"])
    with pytest.raises(TypeError):
        resolve_free(model, [3])
    with pytest.raises(ValueError, match="transform"):
        fj.Coefficient(transform="cubic")
