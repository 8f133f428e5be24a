"""The route-offset plot: FDE, minADE₁ and HitRate₁ against the route offset, one line per predictor.

matplotlib (Agg, no display) draws it from evaluation reports (``schemas/eval-report.schema.json``).
"""

from __future__ import annotations

import io
from pathlib import Path

from ..files import atomic_write_bytes

PLOTTED = (("FDE", "FDE (m)"), ("minADE_1", "minADE₁ (m)"), ("HitRate_1", "HitRate₁"))


def offset_plot(reports: list[dict], path: Path | str, title: str = "", option: str = "") -> Path:
    """Write a PNG with one panel per metric of :data:`PLOTTED`: the mean over repeats at each route
    offset, with ± one standard deviation across repeats as error bars, a line per report's model.

    Args:
        reports: evaluation reports; each needs a ``perturbation`` list of levels.
        path: the PNG to write (its folder is created), atomically; a failed write is one
            :class:`OutputError` (naming ``option``, the flag that chose it) and leaves nothing.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PLOTTED), figsize=(4.2 * len(PLOTTED), 3.6), constrained_layout=True)
    for rep in reports:
        levels = sorted(rep["perturbation"], key=lambda lv: lv["offset_m"])
        x = [lv["offset_m"] for lv in levels]
        for ax, (key, _) in zip(axes, PLOTTED):
            if not levels or key not in levels[0]["mean"]:
                continue
            y = [lv["mean"][key] for lv in levels]
            err = [lv["std"].get(key, 0.0) for lv in levels]
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=rep.get("label", rep["model"]))
    for ax, (_, name) in zip(axes, PLOTTED):
        ax.set_xlabel("route offset ± (m)")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, png.getvalue(), option)
