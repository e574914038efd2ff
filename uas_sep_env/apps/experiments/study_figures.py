"""Shared finishing of the study figures whose panels share the adversarial-R axis."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["R_AXIS_LABEL", "finish_r_axis_figure"]

R_AXIS_LABEL = "degradation intensity R (adversarial)"


def finish_r_axis_figure(fig: Any, panels: Sequence[tuple[Any, str]], suptitle: str, path: Path) -> None:
    """Label every ``(axes, title)`` panel against R, grid it, put the legend on the first
    panel, title the figure and save it to ``path``."""
    for ax, title in panels:
        ax.set_xlabel(R_AXIS_LABEL)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    panels[0][0].legend(fontsize=7)
    fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path)
