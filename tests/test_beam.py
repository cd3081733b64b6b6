"""Cantilever modes and Galerkin constants against textbook values and identities."""

import numpy as np
import pytest

import feh_jax as fj

# Blevins, Formulas for Natural Frequency and Mode Shape, Table 8-1 (clamped-free).
TEXTBOOK_ROOTS = [1.87510407, 4.69409113, 7.85475744, 10.99554073, 14.13716839]


def test_roots_textbook():
    np.testing.assert_allclose(fj.cantilever_roots(5), TEXTBOOK_ROOTS, rtol=1e-8)
    lam = fj.cantilever_roots(12)
    np.testing.assert_allclose(1 + np.cos(lam) * np.cosh(lam), 0, atol=1e-6 * np.cosh(lam).max())
    # Asymptotics lambda_i -> (2i - 1) pi / 2.
    assert abs(lam[-1] - 23 * np.pi / 2) < 1e-9


def test_first_mode_constants_match_published_values():
    c = fj.modal_constants(1)
    assert c.lam[0] == pytest.approx(1.87510, abs=5e-6)
    assert c.z_tip[0] == pytest.approx(2.0, rel=1e-12)
    assert c.dz_tip[0] == pytest.approx(2.7530, abs=5e-5)
    assert c.n12[0, 0] == pytest.approx(0.8582, abs=5e-5)
    assert c.n11[0, 0] == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("i", range(8))
def test_boundary_conditions_and_eigen_equation(i):
    lam = fj.cantilever_roots(8)[i]
    z = lambda xi, d=0: fj.mode_shape(xi, lam, d)
    scale = lam**3
    assert abs(z(0.0)) < 1e-10 and abs(z(0.0, 1)) < 1e-10 * lam
    assert abs(z(1.0, 2)) < 1e-9 * scale and abs(z(1.0, 3)) < 1e-9 * scale * lam
    xi = np.linspace(0, 1, 11)
    # z'''' = lambda^4 z: the eigenfunctions solve the Euler-Bernoulli equation.
    np.testing.assert_allclose(z(xi, 4), lam**4 * z(xi), atol=1e-8 * lam**4)
    assert abs(abs(z(1.0)) - 2.0) < 1e-10


def test_orthogonality_independent_quadrature():
    n = 6
    lam = fj.cantilever_roots(n)
    xi = np.linspace(0, 1, 20001)
    Z = np.stack([fj.mode_shape(xi, li) for li in lam])
    D2 = np.stack([fj.mode_shape(xi, li, 2) for li in lam])
    G = np.trapezoid(Z[:, None] * Z[None], xi, axis=-1)
    np.testing.assert_allclose(G, np.eye(n), atol=1e-6)
    # (z_i'', z_j'') = lambda_i^4 delta_ij: stiffness orthogonality.
    H = np.trapezoid(D2[:, None] * D2[None], xi, axis=-1)
    np.testing.assert_allclose(H, np.diag(lam**4), atol=1e-5 * lam.max() ** 4)


def test_n12_by_parts_identity():
    """(z_i, z_j'') = z_i(L) z_j'(L) - (z_i', z_j'), with an independent trapezoid rule."""
    n = 4
    c = fj.modal_constants(n)
    xi = np.linspace(0, 1, 40001)
    D1 = np.stack([fj.mode_shape(xi, li, 1) for li in c.lam])
    P = np.trapezoid(D1[:, None] * D1[None], xi, axis=-1)
    expected = np.outer(c.z_tip, c.dz_tip) - P
    np.testing.assert_allclose(c.n12, expected, atol=1e-6)


def test_static_tip_deflection_closed_form(model):
    """p L^3/(3EJ) from the beam, and as the N-mode Galerkin sum sum_i z_i(L)^2/K_ii."""
    beam = model.beam
    p = 0.565
    w = float(beam.static_tip_deflection(p))
    assert w == pytest.approx(p * 0.108**3 / (3 * float(beam.E) * float(beam.b * beam.h**3 / 12)))
    errs = []
    for n in (1, 2, 4, 8):
        m = fj.Harvester(beam=beam, vi=fj.VibrationInducer(m=0.0), n_modes=n).modal()
        w_n = float(m.z_tip @ np.linalg.solve(np.asarray(m.K), np.asarray(m.z_tip)) * p)
        errs.append(abs(w_n / w - 1))
    assert errs[0] == pytest.approx(1 - 12 / fj.cantilever_roots(1)[0] ** 4, rel=1e-6)  # 2.9 %
    assert errs[-1] < 2e-4 and all(a > b for a, b in zip(errs, errs[1:], strict=False))


def test_omega10_exact_root(model):
    lam = fj.cantilever_roots(1)[0]
    b = model.beam
    assert float(b.omega10) == pytest.approx(float(b.a) * (lam / 0.108) ** 2, rel=1e-14)
    assert lam != 1.875 and abs(lam - 1.875) < 2e-4


def test_bad_mode_count():
    with pytest.raises(ValueError, match="positive integer"):
        fj.cantilever_roots(0)
    with pytest.raises(ValueError, match="n_modes"):
        fj.Harvester(beam=fj.default_model().beam, vi=fj.VibrationInducer(m=0.0), n_modes=0)
    with pytest.raises(ValueError, match="mu"):
        fj.tip_mass_root(-1.0)
