"""The harvester's rest branch (Hopf points with direction, divergence) and `feh-jax
continue` on a Parkinson-Smith table: both folds and the unstable branch between them."""

import json

import equinox as eqx
import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax.cli import main


def test_rest_branch_hopf_and_divergence(model, table):
    """Default: the complex pair turns real (no Hopf) and divergence follows; with
    zeta_s = 0.2 a destabilising Hopf appears near 0.545 m/s at the rest eigenfrequency."""
    b = fj.rest_bifurcations(model, 0.5, 0.7, table, n=101)
    assert [x["type"] for x in b] == ["divergence"]
    assert b[0]["p"] == pytest.approx(0.6608, abs=2e-4) and b[0]["direction"] == "destabilising"
    damped = model.with_effect(fj.StructuralDamping(0.2))
    b = fj.rest_bifurcations(damped, 0.5, 0.7, table, n=101)
    hopf = [x for x in b if x["type"] == "hopf"]
    assert hopf[0]["direction"] == "destabilising"
    assert hopf[0]["p"] == pytest.approx(0.545, abs=2e-3)
    lam = np.asarray(fj.rest_eigenvalues(damped, hopf[0]["p"], table))
    k = int(np.argmax(lam.imag))
    assert abs(lam[k].real) < 1e-6 * abs(lam[k])
    assert hopf[0]["omega_rad_s"] == pytest.approx(float(lam[k].imag), rel=1e-9)


def test_restabilising_hopf_is_not_an_onset(model, table):
    """The lift reversed: the rest position is unstable at low U (the VI's negative damping),
    the reversed lift's damping grows with U and restabilises it at a Hopf point, then it
    diverges statically. For one mode Re(lambda) = -C/(2M) is linear in U, so the Hopf point
    is the root of the line through two speeds. The sweep reports no onset (the old rule gave
    the divergence speed) and both crossings with their types."""
    fl = eqx.tree_at(lambda t: t.F_L, table, -table.F_L)
    b = fj.rest_bifurcations(model, 0.05, 0.9, fl, n=101)
    kinds = [(x["type"], x["direction"]) for x in b]
    assert kinds == [("hopf", "restabilising"), ("divergence", "destabilising")]
    r1, r2 = (float(np.max(np.asarray(fj.rest_eigenvalues(model, U, fl)).real)) for U in (0.1, 0.2))
    assert r1 < 0 and b[0]["p"] == pytest.approx(0.1 - 0.1 * r1 / (r2 - r1), rel=1e-8)
    res = fj.sweep(model, U=[0.05, 0.9], table=fl, t1=5.0)
    assert res.onset_velocity is None and res.onset_below_range
    assert res.divergence_velocity == pytest.approx(b[1]["p"], rel=1e-9)
    assert [(c["type"], c["direction"]) for c in res.crossings] == kinds


def test_rest_bifurcations_compile_once(model, table, compiles):
    """Repeated scans (new ranges, new parameter values, refinements) reuse one program."""
    fj.rest_bifurcations(model, 0.5, 0.7, table, n=101)
    with compiles() as c:
        for k in range(3):
            m = model.set("effects.fluid_beam_position.beta", 3.0 + 0.1 * k)
            b = fj.rest_bifurcations(m, 0.45 + 0.01 * k, 0.75, table, n=101)
            assert [x["type"] for x in b] == ["divergence"]
    assert c.count() == 0, c.names


def _ps_model(model):
    return fj.Harvester(
        beam=model.beam, vi=model.vi, fluid=model.fluid, effects=(fj.StructuralDamping(0.2),)
    )


def test_cli_continue_finds_the_hysteresis_loop(model, tmp_path):
    """Both folds, the unstable branch between them, stable branches outside; the folds lie
    within 3 % of Krylov-Bogoliubov's u = 1.237 and 1.835 times the Hopf speed (the mass
    ratio here is not small, so averaging is only approximate)."""
    fj.save_params(_ps_model(model), tmp_path / "params.json")
    fj.parkinson_smith_table().to_csv(tmp_path / "ps.csv")
    out = tmp_path / "out"
    args = ["continue", "--params", str(tmp_path / "params.json")]
    args += ["--table", str(tmp_path / "ps.csv"), "--U", "0.2:0.8", "--n-steps", "64"]
    r = CliRunner().invoke(main, args + ["--out", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads((out / "branch.json").read_text())
    assert (out / "bifurcation.png").stat().st_size > 10_000
    assert set(d) >= {"U", "amplitude_m", "frequency_Hz", "stable", "bifurcations"}
    kinds = [b["type"] for b in d["bifurcations"]]
    assert kinds.count("fold") == 2 and kinds.count("hopf") == 1
    hopf = [b for b in d["bifurcations"] if b["type"] == "hopf"][0]["U"]
    folds = sorted(b["U"] for b in d["bifurcations"] if b["type"] == "fold")
    np.testing.assert_allclose(np.array(folds) / hopf, [1.237, 1.835], rtol=3e-2)
    U, st = np.array(d["U"]), np.array(d["stable"])
    # Arclength order: stable up to the upper fold, unstable back to the lower, then stable.
    turn = np.nonzero(np.diff(np.sign(np.diff(U))))[0]
    assert len(turn) == 2
    i1, i2 = turn + 1
    assert st[1 : i1 - 1].all() and not st[i1 + 1 : i2].any() and st[i2 + 1 :].all()
    assert U[-1] > 0.75


def test_cli_continue_bad_range():
    r = CliRunner().invoke(main, ["continue", "--U", "0.5", "--out", "/tmp/x"])
    assert r.exit_code != 0 and "START:STOP" in r.output


def test_sweep_by_orbits_matches_single_orbits(model, table):
    """method="orbit": each lane's orbit equals the single-speed orbit; stability per lane."""
    Us = [0.60, 0.63]
    res = fj.sweep(model, Us, table=table, t1=5.0, method="orbit", n_steps=64, critical=False)
    assert res.method_used == ["orbit", "orbit"] and res.stable == [True, True]
    for i, U in enumerate(Us):
        o = fj.harvester_orbit(model, U, table, n_steps=64)
        assert res.half_peak_to_peak_m[i] == pytest.approx(float(o.half_peak_to_peak_m), rel=1e-9)
        assert res.amplitude_m[i] == pytest.approx(float(o.amplitude_m), rel=1e-9)
        assert res.frequency_Hz[i] == pytest.approx(float(o.frequency_Hz), rel=1e-9)
    with pytest.raises(ValueError, match="method"):
        fj.sweep(model, Us, table=table, t1=1.0, method="bogus", critical=False)


def test_sweep_by_orbits_reports_the_orbit_electrical_power(table):
    """With a piezoelectric patch the orbit lanes report the orbit's mean P_el and V amplitude;
    over one exact period the charge energy returns, so mean P_el = -mean P_electromechanical
    (the latter is the power the patch puts into the structure)."""
    m = fj.default_piezo_model(R=8e5)
    res = fj.sweep(m, [0.63], table=table, t1=5.0, method="orbit", n_steps=64, critical=False)
    assert res.method_used == ["orbit"]
    o = fj.harvester_orbit(m, U=0.63, table=table, n_steps=64)
    pel, pem = float(o.mean("P_el")), float(o.mean("P_electromechanical"))
    assert abs(-pel / pem - 1) < 1e-6
    assert res.P_el_W[0] == pytest.approx(pel, rel=1e-9)
    V = np.asarray(o.out["V"])
    assert res.V_amplitude_V[0] == pytest.approx(0.5 * np.ptp(V), rel=1e-3)
    assert res.efficiency[0] == pytest.approx(
        pel / (0.5 * float(m.fluid.rho_f) * 0.63**3 * float(m.vi.D) * float(m.vi.span)), rel=1e-9
    )


def test_normal_form_start_and_multiplier_accuracy(model):
    """Both Hopf starts, 64 or 96 steps per period and the library's default steps give the
    same two folds (at 96, the CLI's default, the unstable branch used to jump onto the
    stable one and run back to the Hopf point, missing the lower fold, and the library's
    default ds_max skipped both: the step control now refuses such a step). Where the
    shooting map is too coarse (64 steps at high speed) the trivial multiplier leaves 1 and
    the branch says so: a warning, and the crossings beside those points marked not reliable;
    at 96 steps it stays within the tolerance."""
    ps, tb = _ps_model(model), fj.parkinson_smith_table()
    a = fj.harvester_continuation(ps, (0.2, 0.8), tb, n_steps=64, ds_max=0.08)
    b = fj.harvester_continuation(ps, (0.2, 0.8), tb, n_steps=64, ds_max=0.08, start="normal_form")
    c = fj.harvester_continuation(ps, (0.2, 0.8), tb, n_steps=96, ds_max=0.08)
    d = fj.harvester_continuation(ps, (0.2, 0.8), tb)  # the library's defaults (ds_max 0.5)
    assert "by eigenvector" in a.status and "by normal_form (supercritical)" in b.status
    folds = [sorted(x["p"] for x in br.of_type("fold")) for br in (a, b, c, d)]
    assert len(folds[0]) == 2
    np.testing.assert_allclose(folds[1], folds[0], rtol=1e-4)
    np.testing.assert_allclose(folds[2], folds[0], rtol=1e-3)
    np.testing.assert_allclose(folds[3], folds[0], rtol=1e-3)  # skipped both, before
    tol = fj._continuation.TRIVIAL_TOL
    for br in (a, b):
        assert br.trivial_error.shape == br.p.shape
        assert (br.trivial_error[br.p < 0.6] < tol).all()
        bad = br.trivial_error > tol
        assert bad.any() and br.warnings and "raise n_steps" in br.warnings[0]
        for x in br.bifurcations:
            if "reliable" in x:  # a multiplier crossing, read next to points i, i + 1
                assert x["reliable"] == (not bad[x["index"]] and not bad[x["index"] + 1])
    assert (c.trivial_error < tol).all() and c.warnings == []


def test_continuation_bad_start_and_old_order(model, table):
    with pytest.raises(ValueError, match="start must be 'normal_form' or 'eigenvector'"):
        fj.harvester_continuation(model, (0.5, 0.7), table, start="hopf")
    with pytest.raises(TypeError, match=r"harvester_continuation\(model, p_range, table\)"):
        fj.harvester_continuation(model, table, (0.5, 0.7))


def test_cli_continue_marks_unreliable_points_and_strict_fails(tmp_path):
    """A coarse, short run on the default model: branch.json says per point whether its
    stability is reliable, a branch out of max_points warns that it stopped short of the
    range, and --strict turns the warnings into a non-zero exit (outputs still written)."""
    out = tmp_path / "out"
    args = ["continue", "--U", "0.6:0.7", "--n-steps", "32", "--max-points", "4"]
    r = CliRunner().invoke(main, args + ["--out", str(out), "--strict"])
    assert r.exit_code != 0 and "--strict" in r.stderr
    assert "short of the requested" in r.stderr and "max_points = 4" in r.stderr
    d = json.loads((out / "branch.json").read_text())
    assert d["status"] == "max_points" and len(d["reliable"]) == len(d["U"]) == 4
    err = np.array(d["trivial_multiplier_error"])
    assert d["reliable"] == [bool(e <= 1e-2) for e in err]
    # amplitude_m is the fundamental here too, as in sweep.json; half peak to peak beside it.
    a, h = np.array(d["amplitude_m"]), np.array(d["half_peak_to_peak_m"])
    assert a.shape == (4,) and np.all((1.0 < h / a) & (h / a < 1.15))
    assert (out / "bifurcation.png").stat().st_size > 10_000


def _branch(amplitude, trivial_error):
    n = len(amplitude)
    return fj.Branch(
        s=np.arange(n, dtype=float),
        p=np.linspace(0.6, 0.7, n),
        T=np.full(n, 0.28),
        y0=np.zeros((n, 2)),
        amplitude=np.asarray(amplitude, float),
        multipliers=np.ones((n, 2), complex),
        stable=np.ones(n, bool),
        bifurcations=[],
        param="U",
        trivial_error=np.asarray(trivial_error, float),
    )


def test_branch_past_small_deflection_warns_and_unreliable_points_are_drawn(model, tmp_path):
    from matplotlib.figure import Figure

    from feh_jax import plots
    from feh_jax._harvester_continuation import _past_small_deflection
    from feh_jax._validity import deflection_limit

    limit = deflection_limit(model) * float(model.beam.L)
    br = _branch([0.5 * limit, 2 * limit], [1e-4, 0.9])
    assert list(br.reliable) == [True, False]
    (w,) = _past_small_deflection(model, br)
    assert "small-deflection limit" in w and "U = 0.7" in w
    assert _past_small_deflection(model, _branch([0.5 * limit], [0.0])) == []
    ax = plots.bifurcation_diagram(br, ax=Figure().gca())
    assert "stability not reliable" in [t.get_text() for t in ax.get_legend().get_texts()]
