"""The PNG maps keep their legends off the data: every legend's box is outside every
axes' box (the plan map, the run folder's map and time series)."""

from __future__ import annotations

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from test_outputs import _record
from test_plan import request

from gcs.outputs import write_run_folder
from gcs.plan import build_plan
from gcs.plan_map import plot_plan

pytestmark = pytest.mark.unit


@pytest.fixture
def figures(monkeypatch):
    """Every figure saved while the test runs (drawn, so boxes are final)."""
    seen: list[Figure] = []
    save = Figure.savefig

    def spy(self, *args, **kw):
        out = save(self, *args, **kw)
        seen.append(self)
        return out

    monkeypatch.setattr(Figure, "savefig", spy)
    return seen


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 - 1 and b.x0 < a.x1 - 1 and a.y0 < b.y1 - 1 and b.y0 < a.y1 - 1


def _check(fig: Figure) -> int:
    if not hasattr(fig.canvas, "get_renderer"):  # pyplot closed it: draw on a new Agg canvas
        FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_visible() and ax.has_data()]
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    for leg in legends:
        box = leg.get_window_extent(renderer)
        for ax in axes:
            assert not _overlaps(box, ax.get_window_extent(renderer)), (fig, ax.get_title())
    return len(legends)


def test_the_plan_map_legend_is_off_the_axes(figures, tmp_path):
    plot_plan(build_plan(request()), tmp_path / "plan.png")
    assert figures and sum(_check(f) for f in figures) >= 1


def test_the_run_maps_legends_are_off_the_axes(figures, tmp_path):
    write_run_folder(_record(), tmp_path)
    assert len(figures) >= 2 and sum(_check(f) for f in figures) >= 2
