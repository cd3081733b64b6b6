"""Discovery beyond the library (issue 21): a user's candidates compose with the library's,
and a frequency coefficient starts from the residual spectral lines; reduced proofs of the
discovery stage on generated campaigns (three speeds, 20-s records)."""

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import pytest

import feh_jax as fj

U3 = (0.55, 0.59, 0.63)
FAST = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=2)


class Shake(fj.AbstractEffect):
    """A user's fixed-frequency tip force F_s sin(2 pi f_s t) (N, Hz): a pump's vibration."""

    name: ClassVar[str] = "test_shake"
    coefficients: ClassVar[tuple] = ("F_s", "f_s")
    meta: ClassVar[dict] = {
        "F_s": fj.Coefficient(scale=1e-3, unit="N"),
        "f_s": fj.Coefficient(transform="log", sign=1, positive=True, unit="Hz", lines="Hz"),
    }
    F_s: float = eqx.field(converter=float, default=0.0)
    f_s: float = eqx.field(converter=float, default=5.0)

    def force(self, ctx):
        return self.F_s * jnp.sin(2 * jnp.pi * self.f_s * ctx.t) * ctx.modal.z_tip


def test_coefficient_lines_is_checked():
    with pytest.raises(ValueError, match="lines must be one of"):
        fj.Coefficient(lines="rad/s")
    assert fj.VortexShedding.info("St").lines == "strouhal"


def test_user_candidate_composes_and_its_frequency_starts_from_the_line(model, table):
    """`[*fj.CANDIDATES, MyEffect(...)]` on the default model: the candidates it carries are
    skipped and listed; the user's shake, started 2 % off (4.9 Hz for 5.0 Hz), starts from
    the line instead, is named alone, and its frequency is recovered within 0.5 %."""
    truth = model.with_effect(Shake(F_s=4e-3, f_s=5.0))
    camp = fj.synthetic_campaign(truth, table, U3, T=20.0, fs=60.0, noise=2e-4, seed=3)
    cands = [*fj.CANDIDATES, Shake(f_s=4.9)]
    d = fj.diagnose(model, camp, table, candidates=cands, settings=FAST, progress=False)
    print(d.verdict)
    assert set(d.skipped) == {"fluid_beam_velocity", "fluid_beam_position"}
    assert any(abs(s["effects.test_shake.f_s"] / 5.0 - 1) < 0.005 for s in d.starts["test_shake"])
    assert d.named_effects == ["test_shake"]
    c = d.steps[0]["coefficients_final"]
    assert abs(c["f_s"] / 5.0 - 1) < 0.005
    assert abs(abs(c["F_s"]) / 4e-3 - 1) < 0.2
    assert d.adequacy["explained"], d.adequacy
    with pytest.raises(ValueError, match="no candidate left"):
        fj.diagnose(model, camp, table, candidates=["fluid_beam_velocity"], progress=False)
