"""params.json: round trip and a clear error for every bad input."""

import copy
import json

import numpy as np
import pytest

import feh_jax as fj

GOOD = {
    "beam": {"L": 0.108, "b": 0.05, "h": 0.000316, "E": 2.34e11, "rho": 7171},
    "vi": {"m": 0.0038, "D": 0.016, "span": 0.05},
    "fluid": {"rho_f": 1000.0},
    "effects": {
        "axial_tip_force": {},
        "fluid_beam_velocity": {"gamma": 0.0626},
        "fluid_beam_position": {"beta": 3.11},
    },
}


def test_example_params_load_and_round_trip(tmp_path):
    m = fj.model_from_dict(GOOD)
    assert m.effect_names == ("axial_tip_force", "fluid_beam_velocity", "fluid_beam_position")
    p = tmp_path / "p.json"
    fj.save_params(m, p)
    m2 = fj.load_params(p)
    assert fj.model_to_dict(m2) == fj.model_to_dict(m)


def _bad(mutate):
    d = copy.deepcopy(GOOD)
    mutate(d)
    return d


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda d: d["beam"].pop("E"), "beam.E"),
        (lambda d: d.pop("vi"), "section 'vi'"),
        (lambda d: d["beam"].update(L=-0.1), "beam.L must be > 0"),
        (lambda d: d["beam"].update(rho=0), "beam.rho must be > 0"),
        (lambda d: d["fluid"].update(rho_f=-1000), "fluid.rho_f"),
        (lambda d: d["vi"].update(m=-0.001), "vi.m must be >= 0"),
        (lambda d: d["vi"].update(D="wide"), "vi.D must be a number"),
        (lambda d: d["beam"].update(h=float("nan")), "beam.h must be finite"),
        (lambda d: d["effects"].update(magic={}), "unknown effect 'magic'"),
        (lambda d: d["effects"].update(fluid_beam_velocity={"gama": 0.1}), "unknown coefficient"),
        (lambda d: d["effects"].update(added_mass={"m_a": -1.0}), "added_mass"),
        (lambda d: d.update(n_modes=0), "n_modes"),
        (lambda d: d["beam"].update(L="0.108"), "beam.L must be a number, not the string '0.108'"),
        (
            lambda d: d["effects"].update(fluid_beam_velocity={"gamma": "0.1"}),
            "gamma must be a number, not the string '0.1'",
        ),
        (lambda d: d["beam"].update(Lenght=d["beam"].pop("L")), "beam.Lenght; did you mean 'L'"),
        (lambda d: d["beam"].update(thicknes=1e-3), "beam.thicknes; did you mean 'h'"),
        (lambda d: d["vi"].update(M=0.1), "unknown key vi.M; did you mean 'm'"),
        (lambda d: d["fluid"].update(rho=998), "unknown key fluid.rho; did you mean 'rho_f'"),
        (lambda d: d.update(efects=d.pop("effects")), "section 'efects'; did you mean 'effects'"),
    ],
)
def test_bad_params(mutate, match):
    with pytest.raises(ValueError, match=match):
        fj.model_from_dict(_bad(mutate))


def test_free_form_top_level_keys_are_kept_allowed():
    m = fj.model_from_dict({**GOOD, "notes": "flume 2023", "source": {"paper": "Appl. Sci."}})
    assert m.effect_names == fj.model_from_dict(GOOD).effect_names


def test_invalid_json(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        fj.load_params(p)


def test_default_files_are_consistent():
    m = fj.default_model()
    prov = fj._defaults.provenance()
    assert float(m.vi.m) == pytest.approx(prov["vi_mass_kg"], rel=1e-12)
    d = json.loads(fj._defaults.data_path("params.json").read_text())
    assert "notes" in d  # extra keys are allowed
    t, w = fj.reconstructed_record()
    assert t[-1] == pytest.approx(45.0) and np.std(w) > 5e-3


def test_parameter_paths_get_set(model):
    """Every params.json path reads back what model_to_dict writes, and `set` is traceable."""
    import jax

    d = fj.model_to_dict(model)
    paths = model.parameter_paths()
    assert "effects.fluid_beam_position.beta" in paths and "vi.m" in paths
    for p in paths:
        node = d
        for part in p.split("."):
            node = node[part]
        assert float(model.get(p)) == node
    m2 = model.set("effects.fluid_beam_position.beta", 2.5)
    assert float(m2.effect("fluid_beam_position").beta) == 2.5
    assert float(model.get("effects.fluid_beam_position.beta")) == 3.11
    g = jax.grad(lambda L: model.set("beam.L", L).beam.omega(1)[0])(model.beam.L)
    eps = 1e-7
    fd = (
        model.set("beam.L", model.beam.L + eps).beam.omega(1)[0]
        - model.set("beam.L", model.beam.L - eps).beam.omega(1)[0]
    ) / (2 * eps)
    assert abs(g - fd) < 1e-5 * abs(fd)


@pytest.mark.parametrize("bad", ["beam.Lenght", "effects.cubic.k3", "vi", "effects"])
def test_parameter_path_errors(model, bad):
    with pytest.raises(ValueError):
        model.get(bad)
    with pytest.raises(TypeError):
        model.get(3)
