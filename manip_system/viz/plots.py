"""Matplotlib figures for the notebooks: training loss, grasp weights, the score field, denoising
progress, and evaluation results (success by split with 95 % intervals, timing breakdown).

Every function returns a closed :class:`matplotlib.figure.Figure` (a notebook shows it once when it
is a cell's last value; ``fig.savefig(path)`` writes it). They read data only; nothing is computed
here that the data does not already hold, except medians and unit conversions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from manip_system.learning.introspect import Denoising, GraspFieldView, ScoreField

#: Success keys of an evaluation summary and their labels.
SUCCESS_KEYS = (("pick_success", "pick"), ("place_success", "place"), ("success", "total"))


def _figure(ncols: int = 1, size: tuple[float, float] = (6.0, 4.0), **kw):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=size, **kw)
    plt.close(fig)
    return fig, axes


def plot_loss_curve(loss_curve: Sequence[Sequence[float]], title: str = "training loss") -> Figure:
    """Loss per step and its moving average from a training report's ``loss_curve``
    (rows ``[step, loss, moving average]``), log scale."""
    c = np.asarray(loss_curve, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0:
        raise ValueError(f"loss_curve must be rows of [step, loss, moving average], got shape {c.shape}")
    fig, ax = _figure()
    ax.plot(c[:, 0], c[:, 1], ".", ms=3, alpha=0.5, label="loss (one demo per step)")
    ax.plot(c[:, 0], c[:, 2], "-", lw=2, label="moving average")
    ax.set(xlabel="step", ylabel="denoising score-matching loss", title=title)
    if np.all(c[:, 1:] > 0):
        ax.set_yscale("log")
    ax.legend()
    return fig


def plot_grasp_weights(view: GraspFieldView, title: str = "grasp query-point weights") -> Figure:
    """The grasp field's query points in G, seen from the side (x-z) and the front (y-z), coloured by weight."""
    fig, axes = _figure(2, (9.0, 4.0), constrained_layout=True)
    p, w = view.points, view.weights
    for ax, (i, name) in zip(axes, ((0, "x_G"), (1, "y_G"))):
        sc = ax.scatter(p[:, i], p[:, 2], c=w, cmap="viridis", s=40, vmin=0.0)
        ax.set(xlabel=f"{name} [m]", ylabel="z_G (approach) [m]", aspect="equal")
    fig.colorbar(sc, ax=axes, label="weight w_i")
    fig.suptitle(title)
    return fig


_PLANE = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def plot_score_slice(field: ScoreField, plane: str = "xy", title: str | None = None) -> Figure:
    """Arrows of the translational score (in W, the plane's two components) over a grid of
    translations around a pose, coloured by its full norm; the centre pose is the cross."""
    if plane not in _PLANE:
        raise ValueError(f"plane must be one of {sorted(_PLANE)}, got {plane!r}")
    a, b = _PLANE[plane]
    off, s = field.offsets * 100.0, field.s_v
    norm = np.linalg.norm(s, axis=1)
    unit = s / np.maximum(norm[:, None], 1e-30)
    fig, ax = _figure(size=(5.5, 4.5))
    q = ax.quiver(off[:, a], off[:, b], unit[:, a], unit[:, b], norm, cmap="magma", angles="xy", pivot="mid")
    ax.plot([0], [0], "c+", ms=14, mew=2)
    fig.colorbar(q, ax=ax, label="|s_v| [1/m]")
    names = "xyz"
    ax.set(xlabel=f"Δ{names[a]} [cm]", ylabel=f"Δ{names[b]} [cm]", aspect="equal",
           title=title or f"translational score around the pose, t = {field.t:g} "
                          f"({100 * field.toward_centre():.0f}% point back)")
    return fig


def plot_denoising_progress(denoising: Denoising, title: str = "denoising: distance to the end of each path") -> Figure:
    """Per particle, the translation [cm] and rotation [deg] from its final pose along the steps
    (returned candidates in colour, the others grey)."""
    path = denoising.path
    dp = np.linalg.norm(path[:, :, :3, 3] - path[-1:, :, :3, 3], axis=-1) * 100.0
    cos = (np.einsum("spij,pij->sp", path[:, :, :3, :3], path[-1, :, :3, :3]) - 1) / 2
    da = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    fig, axes = _figure(2, (10.0, 4.0), constrained_layout=True)
    chosen = set(int(i) for i in denoising.index)
    for ax, d, label in ((axes[0], dp, "translation [cm]"), (axes[1], da, "rotation [deg]")):
        for p in range(path.shape[1]):
            if p not in chosen:
                ax.plot(d[:, p], color="0.7", lw=0.7)
        for r, p in enumerate(denoising.index):
            ax.plot(d[:, int(p)], lw=1.5, label=f"rank {r}" if r < 3 else None)
        ax.set(xlabel="sampler step", ylabel=label, yscale="symlog")
    axes[0].legend()
    fig.suptitle(title)
    return fig


def plot_success_by_split(reports: Sequence[dict], title: str | None = None) -> Figure:
    """Pick, place and total success rate per split with 95 % Wilson intervals, from
    :func:`manip_system.eval.runner.evaluate` reports (``results.json`` contents)."""
    if not reports:
        raise ValueError("need at least one evaluation report")
    splits = [r["split"] for r in reports]
    x = np.arange(len(splits))
    width = 0.8 / len(SUCCESS_KEYS)
    fig, ax = _figure(size=(max(5.0, 1.8 * len(splits)), 4.0))
    for k, (key, label) in enumerate(SUCCESS_KEYS):
        rates = np.array([r["summary"]["success"][key]["rate"] for r in reports])
        ci = np.array([r["summary"]["success"][key]["ci95"] for r in reports])
        err = np.stack([rates - ci[:, 0], ci[:, 1] - rates])
        ax.bar(x + (k - 1) * width, rates, width, yerr=err, capsize=3, label=label)
    n = [r["summary"]["episodes"] for r in reports]
    ax.set_xticks(x, [f"{s}\n(N={m})" for s, m in zip(splits, n)])
    policy = reports[0].get("policy", "")
    ax.set(ylim=(0, 1.2), yticks=np.linspace(0, 1, 6), ylabel="success rate",
           title=title or f"{reports[0]['task']}, {policy} policy (95% Wilson intervals)")
    ax.legend(loc="upper center", ncol=3)
    return fig


def timing_medians(reports: Sequence[dict]) -> dict[str, dict[str, float]]:
    """``{split: {phase: median wall seconds}}`` over each report's episodes (phases other than
    ``total``; an episode without a phase counts 0 for it)."""
    out = {}
    for r in reports:
        eps = r["episodes"]
        phases = sorted({k for e in eps for k in e.get("timings", {}) if k != "total"})
        out[r["split"]] = {k: float(np.median([e.get("timings", {}).get(k, 0.0) for e in eps])) for k in phases}
    return out


def plot_timing_breakdown(reports: Sequence[dict], title: str = "wall time per episode (median)") -> Figure:
    """Stacked median wall time of every phase (perception, proposal, planning, execution, ...) per split."""
    med = timing_medians(reports)
    splits = list(med)
    phases = sorted({k for v in med.values() for k in v})
    fig, ax = _figure(size=(max(5.0, 1.8 * len(splits)), 4.0))
    bottom = np.zeros(len(splits))
    for ph in phases:
        h = np.array([med[s].get(ph, 0.0) for s in splits])
        ax.bar(splits, h, 0.6, bottom=bottom, label=ph)
        bottom += h
    ax.set(ylabel="seconds", title=title)
    ax.legend(fontsize="small")
    return fig
