"""The one map between physical parameters and the optimiser's coordinates."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj
from feh_jax._coordinates import BETA_START, chart

BETA = "effects.fluid_beam_position.beta"
GAMMA = "effects.fluid_beam_velocity.gamma"


def test_signed_and_log_charts_start_at_zero_and_invert(model):
    ch = chart(model, ["vi.m", GAMMA])
    assert ch.kinds == ("log", "signed")
    assert np.allclose(ch.start, 0.0)
    x = jnp.array([0.3, -0.7])
    m = ch.to_model(model, x)
    v = np.asarray(ch.values(m))
    assert v[0] == pytest.approx(float(model.vi.m) * np.exp(0.3))
    assert v[1] == pytest.approx(float(model.get(GAMMA)) * (1 - 0.7))  # scale = |start|
    assert np.allclose(ch.to_coordinates(v), x)
    # A log value held at zero is off its chart: -inf, without a divide-by-zero warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ch.to_coordinates(np.array([0.0, v[1]]))[0] == -np.inf
    # A zero start: the declared scale (gamma: 0.05), and no log chart from zero.
    z = chart(model.set(GAMMA, 0.0).set("vi.m", 0.0), [GAMMA, "vi.m"])
    assert z.kinds == ("signed", "signed")
    assert float(z.scale[0]) == 0.05 and float(z.scale[1]) == 1.0


def test_softening_chart_stays_below_divergence(model, table):
    U = 0.6  # the default beta, 3.11, is below beta_div = 3.72 there
    bdiv = float(fj.divergence_beta(model, table, U))
    ch = chart(model, [BETA, GAMMA], table, U)
    assert ch.kinds == ("softening", "signed")
    assert np.allclose(ch.start, 0.0)  # centred: the offset is in the chart
    for u in (-5.0, 0.0, 3.0):
        b = float(ch.to_model(model, jnp.array([u, 0.0]), table).get(BETA))
        assert b < bdiv
    x = jnp.array([0.4, 0.1])
    assert np.allclose(ch.to_coordinates(ch.values(ch.to_model(model, x, table))), x)
    # Not centred: the coordinate is measured from divergence, and maps to the same start.
    raw = chart(model, [BETA, GAMMA], table, U, centre=False)
    assert raw.start[0] == pytest.approx(np.log(1 - float(model.get(BETA)) / bdiv))
    b0 = raw.to_model(model, jnp.asarray(raw.start), table).get(BETA)
    assert float(b0) == pytest.approx(float(model.get(BETA)))
    with pytest.raises(ValueError, match="force table"):
        chart(model, [BETA])


def test_a_start_beyond_divergence_moves_to_the_one_fraction(model, table):
    U = 0.7
    bdiv = float(fj.divergence_beta(model, table, U))
    said = []
    ch = chart(model.set(BETA, 1.2 * bdiv), [BETA], table, U, log=said.append)
    assert float(ch.v0[0]) == pytest.approx(BETA_START * bdiv)
    assert len(said) == 1 and "beyond static divergence" in said[0]


def test_inactive_and_absent_coefficients(model, table):
    """Diagnosis's lanes: an inactive `off` coefficient is zero, an inactive softening
    coordinate keeps its start."""
    ch = chart(model, [GAMMA, BETA], table, 0.6, off=(GAMMA,))
    x = jnp.array([1.0, 1.0])
    m = ch.to_model(model, x, table, active=jnp.array([False, False]))
    assert float(m.get(GAMMA)) == 0.0
    assert float(m.get(BETA)) == pytest.approx(float(model.get(BETA)))
    m = ch.to_model(model, x, table, active=jnp.array([True, True]))
    assert float(m.get(GAMMA)) == pytest.approx(2 * float(model.get(GAMMA)))


def test_chart_is_jit_and_grad_friendly(model, table):
    ch = chart(model, ["vi.m", BETA], table, 0.7)
    f = jax.jit(lambda c, x: c.values(c.to_model(model, x, table)))
    D = jax.jacfwd(lambda x: f(ch, x))(jnp.zeros(2))
    assert np.all(np.isfinite(np.asarray(D))) and float(D[0, 0]) == pytest.approx(float(model.vi.m))


def test_declared_signs_bounds_and_the_electrical_block(model):
    from feh_jax._defaults import default_electrical

    pm = model.with_electrical(default_electrical(1e5))
    ch = chart(pm, ["electrical.R", "electrical.x1", "electrical.Gamma", "vi.m"])
    assert ch.kinds[0] == "log" and ch.kinds[3] == "log"
    assert ch.kinds[1] == "signed" and ch.kinds[2] == "signed"
    zeta = chart(
        model.with_effect(fj.make_effect("structural_damping")),
        ["effects.structural_damping.zeta_s"],
    )
    assert list(zeta.admissible([-0.01])) == [False] and list(zeta.admissible([0.01])) == [True]
    assert list(zeta.plausible([0.5])) == [False]
    assert zeta.bounds[0][0] == 0.0 and zeta.bounds[1][0] == 0.2
    with pytest.raises(ValueError, match="finite"):
        chart(pm.set("electrical.R", np.inf), ["electrical.R"])
