"""Learning curves: one panel per task, one line per method, the mean over seeds of the
evaluation return at each evaluation's frame count, shaded ± one standard error."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from simsr.report.runs import Run


def curve(runs: list[Run]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(frames, mean, s.e., n) over ``runs`` (the seeds of one task and method) at every frame
    count any of them evaluated at; each point uses the seeds that have it, so runs of
    different lengths (some still in progress) can be drawn together. s.e. is nan where n < 2
    (:func:`~simsr.report.runs.mean_se`'s statistics, for all frame counts at once: a
    million-row eval.csv takes a second)."""
    frames = np.unique(np.concatenate([r.frames for r in runs]))
    values = np.full((len(runs), len(frames)), np.nan)  # seed x frame count; nan: not evaluated
    for row, run in zip(values, runs):  # a run's frames are increasing, each once (read_rows)
        row[np.searchsorted(frames, run.frames)] = run.returns
    present = ~np.isnan(values)
    n = present.sum(axis=0)
    mean = np.where(present, values, 0.0).sum(axis=0) / n
    squares = np.where(present, (values - mean) ** 2, 0.0).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = np.where(n >= 2, np.sqrt(squares / (n - 1)) / np.sqrt(n), np.nan)  # as mean_se
    return frames, mean, se, n


def method_colors(methods) -> dict[str, tuple]:
    """The same colour for a method in every panel, and a different one for each method (up
    to 20 of them)."""
    from matplotlib import colormaps

    names = sorted(set(methods))
    palette = colormaps["tab10"].colors
    if len(names) > 10:  # tab20 pairs a dark and a light shade of each hue: the darks first
        palette = colormaps["tab20"].colors[0::2] + colormaps["tab20"].colors[1::2]
    return {m: palette[i % len(palette)] for i, m in enumerate(names)}


def curves(runs: list[Run], max_columns: int = 4) -> Figure:
    tasks = sorted({r.task for r in runs})
    colors = method_colors(r.method for r in runs)
    columns = min(max_columns, len(tasks))
    rows = math.ceil(len(tasks) / columns)
    fig = Figure(figsize=(4.5 * columns, 3.5 * rows), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax in axes[len(tasks) :]:
        fig.delaxes(ax)
    for ax, task in zip(axes, tasks):
        for method in sorted({r.method for r in runs if r.task == task}):
            group = [r for r in runs if r.task == task and r.method == method]
            frames, mean, se, n = curve(group)
            ax.plot(frames, mean, color=colors[method], label=f"{method} (n={len(group)})")
            ax.fill_between(
                frames, mean - se, mean + se, where=n >= 2, color=colors[method], alpha=0.2, linewidth=0
            )
        ax.set_title(task)
        ax.set_xlabel("environment frames")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 20k, not 20000: labels that fit
        ax.set_ylabel("episode return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    return fig
