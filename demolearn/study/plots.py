"""Learning-curve figures for the report, drawn with matplotlib (Agg) and returned as PNG data URIs.

One figure per group of seeds (a run's labels without the seed): rollout success rate and
validation loss per epoch, mean over seeds with a +-1 std band (population std, as in the
tables). An epoch's statistic uses the seeds that logged it, so a group with a run still
training draws what it has. PNG rather than SVG: a figure is ~30 kB either way, but a PNG stays
that size however many points a paper-length run logs, and it opens the same in every browser.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from demolearn.study.analysis import RunCurve

SUCCESS_COLOR = "#1f77b4"
VALID_COLOR = "#d62728"
TRAIN_COLOR = "#7f7f7f"


def mean_std(
    curves: Sequence[tuple[Sequence[int], Sequence[float | None]]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(epochs, mean, std, n) over series of (epochs, values); None values are skipped."""
    by_epoch: dict[int, list[float]] = {}
    for epochs, values in curves:
        for e, v in zip(epochs, values, strict=True):
            if v is not None and np.isfinite(v):
                by_epoch.setdefault(int(e), []).append(float(v))
    xs = sorted(by_epoch)
    mean = np.array([np.mean(by_epoch[e]) for e in xs])
    std = np.array([np.std(by_epoch[e]) for e in xs])  # ddof=0: the paper's (and the tables') convention
    n = np.array([len(by_epoch[e]) for e in xs])
    return np.array(xs), mean, std, n


def _band(
    ax: Axes, x: np.ndarray, mean: np.ndarray, std: np.ndarray, *, color: str, label: str, linestyle: str = "-"
) -> None:
    ax.plot(x, mean, color=color, label=label, linestyle=linestyle, marker="o" if len(x) < 30 else None, markersize=3)
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)


def learning_curves(runs: Sequence[RunCurve], title: str) -> str:
    """A PNG data URI: success rate (left) and validation / training loss (right) per epoch.

    A bare `Figure` (not pyplot): it renders through Agg with no display and no global figure
    registry, so a report of a hundred groups leaks nothing.
    """
    fig = Figure(figsize=(8.0, 2.8), dpi=100, layout="constrained")
    ax_s, ax_l = fig.subplots(1, 2)
    seeds = len(runs)
    x, m, s, _ = mean_std([(r.epochs, r.success) for r in runs])
    if len(x):
        _band(ax_s, x, 100 * m, 100 * s, color=SUCCESS_COLOR, label=f"success (mean ± std, {seeds} seeds)")
        ax_s.set_ylim(-5, 105)
    else:
        ax_s.text(0.5, 0.5, "no rollouts", ha="center", va="center", transform=ax_s.transAxes)
    ax_s.set_xlabel("epoch")
    ax_s.set_ylabel("success rate (%)")
    for key, color, style, name in (
        ("valid_loss", VALID_COLOR, "-", "validation loss"),
        ("train_loss", TRAIN_COLOR, "--", "training loss"),
    ):
        x, m, s, _ = mean_std([(r.epochs, getattr(r, key)) for r in runs])
        if len(x):
            _band(ax_l, x, m, s, color=color, label=name, linestyle=style)
    ax_l.set_xlabel("epoch")
    ax_l.set_ylabel("loss")
    for ax in (ax_s, ax_l):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # epochs are whole
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10, parse_math=False)  # a `$` in a variant name is text, not math
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
