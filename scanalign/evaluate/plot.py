"""Recall against the rotation threshold, one curve per method (a PNG via Matplotlib's Agg
canvas; no pyplot, so no global backend state)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from scanalign.evaluate.metrics import recall_curve
from scanalign.io.atomic import atomic_path

THRESHOLDS_DEG = np.linspace(0.0, 30.0, 241)
FINE_THRESHOLDS_DEG = np.geomspace(0.003, 30.0, 241)
"""Log-spaced, for errors far below a degree (the pairs of an aligned sequence), which on
THRESHOLDS_DEG all rise at the first step."""


def plot_recall(panels: Mapping[str, Mapping[str, np.ndarray]], path: Path,
                thresholds_deg: np.ndarray = THRESHOLDS_DEG) -> None:
    """Write a PNG with one panel per entry of `panels` (title -> method -> (N,) RRE in
    degrees, inf for failures): % of pairs with RRE below each threshold."""
    figure = Figure(figsize=(5.0 * len(panels) + 2.0, 4.0), dpi=110, layout="constrained")
    FigureCanvasAgg(figure)
    for i, (title, curves) in enumerate(panels.items()):
        axes = figure.add_subplot(1, len(panels), i + 1)
        for j, (method, rre) in enumerate(curves.items()):
            ours = method.startswith(("net", "scanalign"))
            axes.plot(thresholds_deg, recall_curve(rre, thresholds_deg), label=method,
                      color=colormaps["tab20"](j % 20), linestyle="-" if ours else "--")
        axes.set(title=f"{title} (n={max((len(r) for r in curves.values()), default=0)})",
                 xlabel="rotation threshold (deg)", ylabel="recall (% of pairs)",
                 xlim=(thresholds_deg[0], thresholds_deg[-1]), ylim=(0, 100))
        if thresholds_deg[0] > 0 and thresholds_deg[-1] / thresholds_deg[0] > 100:
            axes.set_xscale("log")
        axes.grid(alpha=0.3)
    # scanalign's methods solid, the peers dashed; one legend beside the panels
    figure.legend(*figure.axes[0].get_legend_handles_labels(), loc="outside right upper",
                  fontsize="small")
    with atomic_path(Path(path)) as tmp:
        figure.savefig(tmp)
