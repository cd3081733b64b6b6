"""Force table: grid, interpolation, symmetry, extrapolation policy and CSV I/O."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj


def test_paper_grid(table):
    np.testing.assert_allclose(table.U, [0.567, 0.5985, 0.63, 0.6615, 0.693], atol=1e-12)
    np.testing.assert_allclose(table.alpha_deg, [0, 5, 10, 15, 20], atol=1e-9)
    assert table.F_D.size + table.F_L.size == 50


def test_edges_are_the_grid_ends_read_on_the_host(table, compiles):
    jax.clear_caches()  # so that indexing the device arrays would compile here
    with compiles() as c:
        edges = table.edges()
    assert c.count() == 0
    assert all(type(e) is float for e in edges)
    assert edges == (0.567, 0.693, pytest.approx(np.deg2rad(20.0), rel=1e-12))
    assert edges[:2] == (float(table.U[0]), float(table.U[-1]))


def test_interpolation_hits_knots(table):
    interp = table.interpolator()
    for i in range(5):
        for j in range(5):
            FD, FL = table(table.U[i], table.alpha[j], interp)
            assert float(FD) == pytest.approx(float(table.F_D[i, j]), rel=1e-12, abs=1e-15)
            assert float(FL) == pytest.approx(float(table.F_L[i, j]), rel=1e-12, abs=1e-15)


def test_cubic_reproduces_a_cubic_polynomial():
    """A C1 local cubic spline is exact on polynomials up to degree 2 in each variable."""
    U = fj._force_table.PAPER_U_GRID
    a = np.deg2rad(fj._force_table.PAPER_ALPHA_GRID_DEG)
    f = lambda u, al: 0.3 + 0.5 * u**2 + 0.2 * (u * al) ** 2 + al**2
    FD = f(U[:, None], a[None, :])
    tb = fj.ForceTable(U, a, FD, 0 * FD)
    uq, aq = 0.61, np.deg2rad(7.3)
    assert float(tb(uq, aq)[0]) == pytest.approx(f(uq, aq), rel=1e-10)


def test_symmetry_even_drag_odd_lift(table):
    interp = table.interpolator()
    for a in np.deg2rad([0.3, 4.0, 12.0, 19.0]):
        FDp, FLp = table.signed(0.62, a, interp)
        FDm, FLm = table.signed(0.62, -a, interp)
        assert float(FDp) == pytest.approx(float(FDm), rel=1e-13)
        assert float(FLp) == pytest.approx(-float(FLm), rel=1e-13)
    # C1 across alpha = 0: the one-sided slopes of the signed lift agree.
    g = jax.grad(lambda x: table.signed(0.62, x, interp)[1])
    assert float(g(1e-7)) == pytest.approx(float(g(-1e-7)), rel=1e-5)
    assert np.isfinite(float(g(0.0)))


def test_extrapolation_policy(table):
    interp = table.interpolator()
    # Beyond 20 deg the value at the edge is held.
    a20 = np.deg2rad(20.0)
    np.testing.assert_allclose(table(0.63, np.deg2rad(30.0), interp), table(0.63, a20, interp))
    # Outside the speed range the forces scale with dynamic pressure.
    FD_lo = table(0.5, 0.1, interp)[0]
    FD_edge = table(0.567, 0.1, interp)[0]
    assert float(FD_lo) == pytest.approx(float(FD_edge) * (0.5 / 0.567) ** 2, rel=1e-12)
    assert all(np.isfinite(float(v)) for v in table(2.0, 1.0, interp))
    assert bool(table.outside(0.7, 0.0)) and bool(table.outside(0.6, -0.4))
    assert not bool(table.outside(0.6, -0.3))


def test_csv_roundtrip(tmp_path, table):
    p = tmp_path / "t.csv"
    table.to_csv(p)
    t2 = fj.ForceTable.from_csv(p)
    np.testing.assert_array_equal(t2.F_D, table.F_D)
    np.testing.assert_array_equal(t2.F_L, table.F_L)
    np.testing.assert_allclose(t2.alpha, table.alpha, rtol=1e-15)


def _write(path, rows, header="U,alpha_deg,F_D,F_L"):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def _grid_rows():
    return [[u, a, 0.3, 0.01 * a] for u in (0.5, 0.6) for a in (0, 10, 20)]


def test_csv_errors(tmp_path):
    with pytest.raises(ValueError, match="missing column"):
        fj.ForceTable.from_csv(_write(tmp_path / "a.csv", _grid_rows(), "U,alpha_deg,F_D"))
    rows = _grid_rows()[:-1]
    with pytest.raises(ValueError, match="not rectangular"):
        fj.ForceTable.from_csv(_write(tmp_path / "b.csv", rows))
    rows = _grid_rows()
    rows[2][3] = "nan"
    with pytest.raises(ValueError, match="non-finite"):
        fj.ForceTable.from_csv(_write(tmp_path / "c.csv", rows))
    rows = _grid_rows()
    rows[1][2] = -0.1
    with pytest.raises(ValueError, match="negative drag"):
        fj.ForceTable.from_csv(_write(tmp_path / "d.csv", rows))
    rows = _grid_rows()
    rows[0][2] = "abc"
    with pytest.raises(ValueError, match="line 2"):
        fj.ForceTable.from_csv(_write(tmp_path / "e.csv", rows))
    rows = [[u, a + 5, 0.3, 0.0] for u in (0.5, 0.6) for a in (0, 10)]
    with pytest.raises(ValueError, match="start at 0"):
        fj.ForceTable.from_csv(_write(tmp_path / "f.csv", rows))


def test_shape_errors():
    with pytest.raises(ValueError, match="shape"):
        fj.ForceTable(
            np.array([0.5, 0.6]), np.array([0.0, 0.1]), np.zeros((3, 2)), np.zeros((2, 2))
        )
    with pytest.raises(ValueError, match="1-D"):
        fj.ForceTable(np.array([0.5]), np.array([0.0, 0.1]), np.zeros((1, 2)), np.zeros((1, 2)))


def test_gradients_wrt_table_entries_are_finite_and_nonzero(table):
    def f(FL):
        tb = fj.ForceTable(table.U, table.alpha, table.F_D, FL)
        return tb.signed(0.62, jnp.deg2rad(-7.0))[1]

    g = jax.grad(f)(table.F_L)
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0.1
