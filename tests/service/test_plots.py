"""matplotlib figures (`service.plots`): maps in metres with a scale bar and the legend outside, the
figures of scenario run, table3 and the benchmarks, and the fallback without matplotlib (issue 11)."""

from __future__ import annotations

import io
import json
import sys

import matplotlib
import numpy as np
import pytest
from PIL import Image

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from planning.scenario import load_scenario  # noqa: E402
from planning.simulate import run_scenario  # noqa: E402
from service import plots  # noqa: E402
from service.cli import main  # noqa: E402

SCENE = {
    "name": "plot me", "map": {"width": 10, "height": 5, "resolution": 0.5, "origin": [2, -1],
                               "rects": [[6, 0, 7, 2]]},
    "dt": 0.05, "duration": 40, "controller": {"mode": "elliptic", "rate_hz": 20},
    "robots": [{"id": "r1", "start": [3, 1.5], "goal": [11, 1.5], "max_speed": 0.8, "radius": 0.2}],
    "obstacles": [{"id": "o1", "radius": 0.2, "velocity": [-0.8, 0], "trigger": {"robot": "r1", "x_ge": 3.5},
                   "spawn": {"relative_to": "r1", "offset": [6, 0.5]}}],
}


def _png(data: bytes) -> Image.Image:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return Image.open(io.BytesIO(data))


def test_map_axes_are_metres_of_the_world_frame_with_a_scale_bar():
    fig, ax = plt.subplots()
    occ = np.zeros((10, 20), bool)
    plots.draw_map(ax, occ, 0.5, (2.0, -1.0))
    assert ax.get_xlim() == (2.0, 12.0) and ax.get_ylim() == (-1.0, 4.0)
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    bars = [a for a in ax.artists if type(a).__name__ == "AnchoredSizeBar"]
    assert len(bars) == 1
    plt.close(fig)


def test_legend_sits_outside_the_map():
    fig, ax = plt.subplots()
    plots.draw_map(ax, np.zeros((4, 4), bool), 1.0, (0.0, 0.0))
    ax.plot([0, 1], [0, 1], label="a")
    plots._legend_outside(ax)
    fig.canvas.draw()
    leg = ax.get_legend().get_window_extent()
    assert leg.x0 > ax.get_window_extent().x1
    plt.close(fig)


def test_nice_scale_lengths():
    assert [plots._nice(x) for x in (0.7, 3.0, 7.9, 42.0)] == [0.5, 2.0, 5.0, 20.0]


def test_scenario_figure_and_cli_png(tmp_path, capsys):
    f = tmp_path / "s.json"
    f.write_text(json.dumps(SCENE))
    sc = load_scenario(f)
    img = _png(plots.scenario_figure(sc, run_scenario(sc)))
    assert img.size[0] > 600 and img.size[1] > 500          # map above, two time series below
    assert len(set(np.asarray(img.convert("L")).ravel().tolist())) > 20
    out = tmp_path / "o.png"
    assert main(["scenario", "run", str(f), "--png", str(out), "--json"]) == 0
    json.loads(capsys.readouterr().out)
    assert _png(out.read_bytes()).size == img.size


def test_table3_figure_per_pair_and_mode():
    modes = (("apf", 3.0, 5.0, None), ("elliptic", 2.0, 5.5, (2.0, 5.6)))
    rows = [{"scenario": p, "mode": m, "safety": False, "response_time": rt, "avoidance_distance": ad,
             "paper_response": paper and paper[0], "paper_avoidance": paper and paper[1],
             "collided": m == "apf"}
            for p in ("table3-0.1-0.2", "table3-0.1-0.4") for m, rt, ad, paper in modes]
    img = _png(plots.table3_figure(rows))
    assert img.size[0] > 500


def test_bench_figure_log_axes():
    series = {"a": ([10, 100, 1000], [1.0, 2.0, 5.0]), "b": ([10, 100], [3.0, 4.0])}
    img = _png(plots.bench_figure("t", series, xlabel="robots", ylabel="ms", logx=True, logy=True))
    assert img.size[0] > 400


def test_without_matplotlib_png_falls_back_to_the_map_picture(tmp_path, capsys, monkeypatch):
    f = tmp_path / "s.json"
    f.write_text(json.dumps(SCENE))
    monkeypatch.setitem(sys.modules, "matplotlib", None)     # import matplotlib -> ImportError
    with pytest.raises(plots.MissingMatplotlib, match="lodestar\\[plot\\]"):
        plots._plt()
    out = tmp_path / "o.png"
    assert main(["scenario", "run", str(f), "--png", str(out)]) == 0
    err = capsys.readouterr().err
    assert "needs matplotlib" in err and out.is_file()
    _png(out.read_bytes())
