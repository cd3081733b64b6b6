"""The modal ODE: Eq. 12 term by term, the N-mode Galerkin model, tip-mass convergence."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj


def _eq12_reference(model, table, U, A, Adot):
    """Eq. 12 with Eq. 14 written out by hand from the paper's symbols (Eq. 13)."""
    b = model.beam
    L, rhoS = float(b.L), float(b.rhoS)
    z1L, dz1L = 2.0, 2.7530109708 / L
    N11, N12 = L, 0.8582436200 / L
    m = float(model.vi.m)
    chi = m * z1L**2 / (rhoS * N11)
    zeta = rhoS * (1 + chi) * N11
    w10 = float(b.omega10)
    gamma = float(model.effect("fluid_beam_velocity").gamma)
    beta = float(model.effect("fluid_beam_position").beta)
    f = fj.quasi_steady_force(table, table.interpolator(), U, z1L * Adot, dz1L * A)
    Fl, Ft = float(f["F_l"]), float(f["F_t"])
    rhs_fluid = 2 * gamma * w10 * Adot + beta * 1000.0 * U**2 / rhoS * A
    return -N12 / zeta * Fl * A - w10**2 / (1 + chi) * A + z1L / zeta * Ft + rhs_fluid


@pytest.mark.parametrize("A,Adot", [(1e-3, 0.02), (-3e-3, 0.05), (4e-3, -0.08), (0.0, 0.0)])
def test_one_mode_is_eq12(model, table, A, Adot):
    modal = model.modal()
    args = (model, modal, table, table.interpolator(), jnp.asarray(0.63))
    dy = fj.vector_field(0.0, jnp.array([A, Adot]), args)
    assert float(dy[0]) == pytest.approx(Adot)
    ref = _eq12_reference(model, table, 0.63, A, Adot)
    # The stiffness and beta terms cancel to ~1/400; compare against the size of the terms.
    scale = float(model.beam.omega10) ** 2 * (abs(A) + abs(Adot) / 100)
    assert abs(float(dy[1]) - ref) < 1e-9 * scale + 1e-12


def test_modal_constants_in_SI(model):
    g = model.galerkin()
    assert g["z1_L"] == 2.0
    assert g["dz1_L"] * 0.108 == pytest.approx(2.7530, abs=5e-5)
    assert g["N12"] * 0.108 == pytest.approx(0.8582, abs=5e-5)
    assert g["omega10"] == pytest.approx(157.0, rel=1e-9)
    m, rhoS = float(model.vi.m), float(model.beam.rhoS)
    assert g["chi"] == pytest.approx(4 * m / (rhoS * 0.108), rel=1e-12)


def _galerkin_frequency(beam, m, n):
    h = fj.Harvester(beam=beam, vi=fj.VibrationInducer(m=m), n_modes=n)
    md = h.modal()
    w2 = np.linalg.eigvals(np.linalg.solve(np.asarray(md.M), np.asarray(md.K)))
    return np.sqrt(np.sort(w2.real)[0])


def test_tip_mass_frequency_converges_to_exact_root(model):
    beam = model.beam
    mu = 0.31
    m = mu * float(beam.rhoS) * 0.108
    lam = fj.tip_mass_root(mu)
    exact = float(beam.a) * (lam / 0.108) ** 2
    errs = [_galerkin_frequency(beam, m, n) / exact - 1 for n in (1, 2, 3, 4, 6, 8)]
    assert 0.003 < errs[0] < 0.007  # "one mode is about 0.5 % off"
    assert all(e >= 0 for e in errs)  # Rayleigh-Ritz: an upper bound
    assert all(a > b for a, b in zip(errs, errs[1:], strict=False))
    assert errs[-1] < 1e-4


def test_tip_mass_root_limits():
    assert fj.tip_mass_root(0.0) == pytest.approx(fj.cantilever_roots(1)[0], rel=1e-12)
    # Heavy tip mass: a massless spring, omega^2 = 3EJ/(m L^3) -> lambda^4 = 3/mu.
    mu = 1e4
    assert fj.tip_mass_root(mu) ** 4 == pytest.approx(3 / mu, rel=1e-3)


def test_n_modes_projects_tip_force(model, table):
    """With N modes, the response to a pure tip force projects with z_i(L)."""
    import dataclasses

    m3 = dataclasses.replace(model, n_modes=3, effects=())
    modal = m3.modal()
    args = (m3, modal, table, table.interpolator(), jnp.asarray(0.63))
    y = jnp.zeros(6).at[3].set(0.01)  # only mode-1 velocity: F_t from the VI
    dy = fj.vector_field(0.0, y, args)
    f = fj.quasi_steady_force(table, table.interpolator(), 0.63, 2.0 * 0.01, 0.0)
    expected = np.linalg.solve(np.asarray(modal.M), np.asarray(modal.z_tip) * float(f["F_t"]))
    np.testing.assert_allclose(dy[3:], expected, rtol=1e-12)


def test_model_errors(model):
    with pytest.raises(ValueError, match="once"):
        fj.Harvester(model.beam, model.vi, effects=(fj.AxialTipForce(), fj.AxialTipForce()))
    with pytest.raises(KeyError):
        model.effect("cubic_stiffness")
    with pytest.raises(ValueError, match="unknown effect"):
        fj.make_effect("magic")
    with pytest.raises(ValueError, match="unknown coefficient"):
        fj.make_effect("fluid_beam_velocity", {"beta": 1.0})


def test_with_and_without_effect(model):
    base = model
    for name in base.effect_names:
        base = base.without_effect(name)
    assert base.effect_names == ()
    m2 = base.with_effect(fj.CubicStiffness(k3=1.0)).with_effect(fj.CubicStiffness(k3=2.0))
    assert m2.effect_names == ("cubic_stiffness",) and float(m2.effect("cubic_stiffness").k3) == 2.0


def test_effect_terms_mode1(model, table):
    """Each library effect adds exactly its tabulated term to A'' for one mode."""
    base = model
    for name in base.effect_names:
        base = base.without_effect(name)
    interp = table.interpolator()
    y = jnp.array([2e-3, 0.03])
    md0 = base.modal()

    def acc(m):
        return float(fj.vector_field(0.7, y, (m, m.modal(), table, interp, jnp.asarray(0.63)))[1])

    a0 = acc(base)
    A, Ad = 2e-3, 0.03
    w1 = float(md0.omega10) / np.sqrt(1 + float(md0.chi))
    zeta = float(md0.zeta)
    cases = [
        (fj.StructuralDamping(zeta_s=0.01), -2 * 0.01 * w1 * Ad),
        (fj.CubicStiffness(k3=1e6), -1e6 * A**3),
        (fj.QuadraticDamping(c_q=50.0), -50.0 * abs(Ad) * Ad),
        (fj.LiftOffset(F_0=0.01), 2 * 0.01 / zeta),
        (
            fj.VortexShedding(F_v=0.02, St=0.2),
            2 * 0.02 * np.sin(2 * np.pi * 0.2 * 0.63 * 0.7 / 0.016) / zeta,
        ),
        (fj.FluidBeamVelocity(gamma=0.05), 2 * 0.05 * float(md0.omega10) * Ad),
        (fj.FluidBeamPosition(beta=2.0), 2.0 * 1000 * 0.63**2 / float(md0.rhoS) * A),
    ]
    for eff, term in cases:
        assert acc(base.with_effect(eff)) - a0 == pytest.approx(term, rel=1e-9), eff.name
    # Added mass: m -> m + m_a in chi and zeta.
    mA = base.with_effect(fj.AddedMass(m_a=1e-3))
    assert float(mA.modal().zeta) == pytest.approx(zeta + 4e-3, rel=1e-12)


def test_vmap_over_parameters(model, table):
    """One sample per call; vmap goes outside (here over gamma)."""
    import equinox as eqx

    interp = table.interpolator()
    y = jnp.array([1e-3, 0.01])

    def acc(g):
        m = eqx.tree_at(lambda h: h.effects[1].gamma, model, g)
        return fj.vector_field(0.0, y, (m, m.modal(), table, interp, jnp.asarray(0.63)))[1]

    gs = jnp.array([0.0, 0.05, 0.1])
    v = jax.vmap(acc)(gs)
    np.testing.assert_allclose(v, [acc(g) for g in gs], rtol=1e-13)
