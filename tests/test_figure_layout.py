"""Every figure of `hopper figures`, drawn from committed archives, inspected before
saving: legends outside the axes and not squeezing them, what the error bars are
said in the figure, the paper's overlay labelled and distinct, sensible ranges."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pytest
from matplotlib.legend import Legend

from hopper.analysis import figures as figs
from hopper.analysis.tables import analyse
from hopper.archive import load_trials

ARCHIVE = Path(__file__).resolve().parents[1] / "archive"
N100_X10 = [ARCHIVE / "cpu_N100_g002_g005.h5", ARCHIVE / "cpu_N100_narrow_exit.h5"]  # two g, many w/d
BARS = ("bars: 95% Wilson intervals", "bars: ± 1 standard error of the fit", "bars: 90% profile-likelihood intervals",
        "bars: ± 1 standard error of the mean", "no error bars")  # fmt: skip


@pytest.fixture(scope="module")
def analysis():
    return analyse(load_trials([str(p) for p in N100_X10]), n_boot=0)


@pytest.fixture(scope="module")
def drawn(analysis):
    built = figs.build_figures(analysis, paper=True)
    yield dict(built)
    plt.close("all")


def legends(ax) -> list[Legend]:
    return [c for c in ax.get_children() if isinstance(c, Legend)]


def check_layout(fig) -> None:
    """Legends lie outside the axes and inside the figure; the axes keep at least
    half the figure's width, 60% of its height and 4 inches of width."""
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    width, height = fig.bbox.width, fig.bbox.height
    for ax in fig.axes:
        box = ax.get_window_extent(renderer)
        assert box.width >= 0.5 * width and box.height >= 0.6 * height, (box, width, height)
        assert box.width / fig.dpi >= 4.0
        assert legends(ax)
        for legend in legends(ax):
            lb = legend.get_window_extent(renderer)
            assert not lb.overlaps(box), (lb, box)
            assert lb.x0 >= -1 and lb.y0 >= -1 and lb.x1 <= width + 1 and lb.y1 <= height + 1, (lb, width, height)


def test_every_figure_is_drawn(drawn):
    names = {name for name, fig in drawn.items() if not isinstance(fig, str)}
    assert names == {"fig3a", "fig3b", "fig4a", "fig4b", "fig6a", "fig6b", "fig7a", "fig7b", "fig9a",
                     "fig5a_g2e-02", "fig5a_g5e-02", "fig5b_g2e-02", "fig5b_g5e-02"}  # fmt: skip


def test_legends_never_squeeze_the_axes(drawn):
    for name, fig in drawn.items():
        check_layout(fig)


def test_every_figure_says_what_its_error_bars_are(drawn):
    for name, fig in drawn.items():
        title = fig.axes[0].get_title()
        assert any(b in title for b in BARS), (name, title)


def test_the_paper_overlay_is_labelled_and_distinct(drawn):
    """Where the paper is overlaid (3b, 4a, 9a at this N0), a legend entry says
    "paper" and its style differs from the data's: dashed, or another marker."""
    for name in ("fig3b", "fig4a", "fig9a"):
        ax = drawn[name].axes[0]
        handles, labels = ax.get_legend_handles_labels()
        papers = [h for h, label in zip(handles, labels) if "paper" in label]
        assert papers, name
        data_markers = {h.lines[0].get_marker() for h, label in zip(handles, labels)
                        if "paper" not in label and hasattr(h, "lines")}  # fmt: skip
        for h in papers:
            line = h.lines[0] if hasattr(h, "lines") else h
            assert line.get_linestyle() == "--" or line.get_marker() not in data_markers, (name, line)


def test_fig5b_explains_open_and_filled_markers(drawn):
    for name in ("fig5b_g2e-02", "fig5b_g5e-02"):
        texts = [t.get_text() for t in drawn[name].axes[0].get_legend().get_texts()]
        assert any(t.startswith("filled") for t in texts) and any(t.startswith("open") for t in texts), texts


def test_fig9a_arch_sizes_start_at_zero(drawn):
    lo, hi = drawn["fig9a"].axes[0].get_ylim()
    assert lo == 0.0 and hi > 3.0


def test_configurations_figure_with_18_curves_stays_readable(analysis):
    """Nine configurations x two g (the same analysis under nine labels): colours
    and markers get one legend each, outside the axes, which keep their size."""
    assert len({c.g for c in analysis.conditions}) == 2
    fig = figs.configurations_plot([(f"configuration-{k}-with-a-long-label", analysis) for k in range(9)])
    try:
        check_layout(fig)
        ax = fig.axes[0]
        titles = [legend.get_title().get_text() for legend in legends(ax)]
        assert titles == ["configuration (colour)", "$g/F_0$ (marker)"]
        assert sum(len(legend.get_texts()) for legend in legends(ax)) == 9 + 2
        assert "bars: 95% Wilson intervals" in ax.get_title()
    finally:
        plt.close(fig)


def test_make_figures_writes_what_build_figures_draws(analysis, drawn, tmp_path):
    written, skipped = figs.make_figures(analysis, tmp_path, paper=True, formats=("png",))
    assert sorted(p.stem for p in written) == sorted(name for name, fig in drawn.items() if not isinstance(fig, str))
    assert all(p.stat().st_size > 10_000 for p in written)
