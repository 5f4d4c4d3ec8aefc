"""viz.plots: every figure shows exactly the numbers it is given (bars, error bars, curves, arrows)."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.core.types import PoseProposals
from manip_system.learning.introspect import Denoising, GraspFieldView, ScoreField, translation_grid
from manip_system.viz import plots


def _report(split: str, flags: list[tuple[bool, bool]], timings: list[dict]) -> dict:
    from manip_system.eval.runner import summarize

    eps = [{"pick_success": p, "place_success": q, "success": p and q, "reason": "r", "timings": t,
            "wall_seconds": 1.0} for (p, q), t in zip(flags, timings)]
    return {"task": "bottle_on_tray", "split": split, "policy": "learned", "summary": summarize(eps), "episodes": eps}


REPORTS = [
    _report("default", [(True, True), (True, False), (True, True), (False, False)],
            [{"proposal": 1.0, "execution": 10.0, "total": 11.0}] * 2 + [{"proposal": 3.0, "execution": 20.0, "total": 23.0}] * 2),
    _report("unseen_poses", [(True, False), (False, False)],
            [{"proposal": 2.0, "planning": 1.0, "total": 3.0}, {"proposal": 4.0, "total": 4.0}]),
]


def test_loss_curve_plots_the_rows() -> None:
    curve = [[1, 2.0, 2.0], [2, 1.0, 1.9], [3, 0.5, 1.7]]
    fig = plots.plot_loss_curve(curve)
    ax = fig.axes[0]
    raw, ema = ax.lines
    np.testing.assert_array_equal(raw.get_xdata(), [1, 2, 3])
    np.testing.assert_array_equal(ema.get_ydata(), [2.0, 1.9, 1.7])
    assert ax.get_yscale() == "log"
    with pytest.raises(ValueError, match="loss_curve"):
        plots.plot_loss_curve([[1, 2.0]])


def test_success_by_split_bars_and_intervals() -> None:
    fig = plots.plot_success_by_split(REPORTS)
    ax = fig.axes[0]
    heights = [p.get_height() for p in ax.patches]
    # grouped by key: pick (default, unseen_poses), place (...), total (...)
    np.testing.assert_allclose(heights, [0.75, 0.5, 0.5, 0.0, 0.5, 0.0])
    ci = REPORTS[0]["summary"]["success"]["pick_success"]["ci95"]
    segs = ax.containers[1].errorbar.lines[2][0].get_segments()  # [errorbar, bars] per key
    np.testing.assert_allclose([segs[0][0][1], segs[0][1][1]], ci)
    assert [t.get_text() for t in ax.get_xticklabels()] == ["default\n(N=4)", "unseen_poses\n(N=2)"]
    with pytest.raises(ValueError, match="at least one"):
        plots.plot_success_by_split([])


def test_timing_medians_and_stacked_breakdown() -> None:
    med = plots.timing_medians(REPORTS)
    assert med["default"] == {"execution": 15.0, "proposal": 2.0}
    assert med["unseen_poses"] == {"planning": 0.5, "proposal": 3.0}  # a missing phase counts 0
    fig = plots.plot_timing_breakdown(REPORTS)
    ax = fig.axes[0]
    tops = {}
    for p in ax.patches:
        x = round(p.get_x() + p.get_width() / 2)
        tops[x] = max(tops.get(x, 0.0), p.get_y() + p.get_height())
    assert tops == {0: pytest.approx(17.0), 1: pytest.approx(3.5)}


def test_score_slice_draws_unit_arrows_at_the_grid() -> None:
    off = translation_grid(0.02, 3, "xz")
    s_v = -off * 50.0
    s_v[4] = [0.0, 0.0, 1.0]
    fig = plots.plot_score_slice(ScoreField(off, np.zeros_like(off), s_v, 0.05), "xz")
    q = fig.axes[0].collections[0]
    np.testing.assert_allclose(q.get_offsets(), off[:, [0, 2]] * 100.0)
    np.testing.assert_allclose(np.hypot(q.U, q.V)[[0, 1, 2]], 1.0)
    np.testing.assert_allclose(q.get_array(), np.linalg.norm(s_v, axis=1))
    assert "100% point back" in fig.axes[0].get_title()
    with pytest.raises(ValueError, match="plane"):
        plots.plot_score_slice(ScoreField(off, off, off, 0.05), "ab")


def test_grasp_weights_and_denoising_figures() -> None:
    rng = np.random.default_rng(0)
    view = GraspFieldView(rng.normal(size=(6, 3)), np.linspace(0, 1, 6), np.zeros((6, 2, 9)))
    fig = plots.plot_grasp_weights(view)
    sc = fig.axes[0].collections[0]
    np.testing.assert_allclose(sc.get_array(), view.weights)
    np.testing.assert_allclose(sc.get_offsets(), view.points[:, [0, 2]])
    path = np.tile(np.eye(4), (5, 3, 1, 1))
    path[:, :, 0, 3] = np.linspace(0.1, 0.0, 5)[:, None]  # every particle moves 10 cm along x
    den = Denoising(PoseProposals(path[-1, :2], np.array([1.0, 0.5])), path, np.array([2, 0]))
    fig = plots.plot_denoising_progress(den)
    lines = fig.axes[0].lines
    assert len(lines) == 3
    np.testing.assert_allclose(lines[0].get_ydata(), [10.0, 7.5, 5.0, 2.5, 0.0])
