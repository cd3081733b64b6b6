"""Figures laid out to a fixed size keep every text on the canvas and off the other panels."""

import types

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

from feh_jax import plots


def _sweep_result(scale):
    """Every status the sweep figure draws, so that the legend is the longest it can be."""
    U = np.linspace(0.3, 0.9, 60)
    status = ["ok"] * 20 + ["left_table", "decayed", "static_divergence", "solver_failure"] * 10
    amp = scale * (1.0 + np.sin(U))
    amp[-6:] = np.nan  # lanes without a value: drawn as a rug, labelled "(no value)"
    return types.SimpleNamespace(
        U=U,
        status=status,
        amplitude_m=amp,
        frequency_Hz=3000.0 + 1e-4 * U,  # an offset label above the axis
        P_f_to_VI_W=-scale * U,
        divergence_velocity=0.85,
        onset_velocity=0.5,
    )


@pytest.mark.parametrize("scale", [1e-9, 1e-2, 1e3])
def test_sweep_figure_keeps_its_texts_on_the_canvas(tmp_path, scale):
    fig = plots.sweep_figure(_sweep_result(scale), tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").stat().st_size > 0
    fig.set_dpi(120)  # as written
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    canvas = fig.bbox
    texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text()]
    labels = {t.get_text() for t in texts}
    assert "static_divergence (no value)" in labels  # the longest entry is in the legend
    for t in texts:
        box = t.get_window_extent(renderer)
        inside = (
            box.x0 >= canvas.x0 - 0.5
            and box.x1 <= canvas.x1 + 0.5
            and box.y0 >= canvas.y0 - 0.5
            and box.y1 <= canvas.y1 + 0.5
        )
        assert inside, f"{t.get_text()!r} leaves the canvas: {box} not in {canvas}"
    axs = fig.axes
    for left, right in zip(axs, axs[1:], strict=False):
        # The right panel's labels and ticks stay clear of the left panel's frame.
        assert right.get_tightbbox(renderer).x0 > left.bbox.x1


def test_design_figure_writes_the_optimize_png(tmp_path):
    """`feh-jax optimize` documents optimize.png; design_figure drew it and never saved it."""
    R = np.geomspace(1e5, 1e6, 5)
    res = types.SimpleNamespace(
        parameters={"electrical.R": 3e5},
        history=[{"P_el_W": [1e-4]}, {"P_el_W": [1.2e-4]}],
        baseline_W=1e-4,
        gain=1.2,
        grid_check={
            "electrical.R": {
                "values": R,
                "P_el_W": 1e-4 * (1 - np.log(R / 3e5) ** 2),
                "coordinate": "log",
                "confirmed": True,
                "best_grid_gain": 1.0,
            }
        },
    )
    plots.design_figure(res, tmp_path / "optimize.png")
    assert (tmp_path / "optimize.png").stat().st_size > 10_000
