"""benchmarks/surface_perception.py: its figure is readable (matplotlib objects, not pixels) and
its yes/no verdict follows the targets."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "surface_perception.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("surface_perception_benchmark", _PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


def test_figure_has_title_units_legend_and_events(bench, tmp_path) -> None:
    import matplotlib.pyplot as plt

    rec = bench.run_episode("sponge", 30.0, 0, {})
    fig = bench.figure([rec], tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 0
    title = fig._suptitle.get_text()
    assert "SlidingProbe" in title and "default" in title and "seed 0" in title
    axes = fig.axes
    assert len(axes) == 3
    for ax in axes:
        assert "(" in ax.get_ylabel() and ")" in ax.get_ylabel()  # a unit on every axis
        assert ax.get_xlabel() == "time (s)"
        assert "sponge 30°" in ax.get_title(loc="left")
    assert "deg" in axes[0].get_ylabel()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("eq. (20)" in lab for lab in labels)  # κ bound named
    assert any("μ̂ ± its bound" in lab for lab in labels)
    assert {"truth", "detected contact", "detected separation", "true contact"} <= set(labels)
    # the legend sits below every panel (it covers no data)
    fig.canvas.draw()
    legend_box = fig.legends[0].get_window_extent()
    for ax in axes:
        assert legend_box.y1 <= ax.get_window_extent().y0
    plt.close(fig)


def test_verdict_names_every_missed_target(bench) -> None:
    good = {key: 0.0 for key, _, _ in bench.TARGETS}
    good.update(valid_frac=0.99, k_cov=0.9, mu_cov=0.9, delay_max=10.0)
    assert bench.missed(good) == []
    bad = dict(good, k_p90=0.23, valid_frac=math.nan)
    assert bench.missed(bad) == ["valid ≥.90", "κ p90 ≤15%"]
