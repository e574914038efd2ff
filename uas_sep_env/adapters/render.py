"""Matplotlib rendering of one airspace: routes, aircraft, sensing ranges, NMACs."""

from __future__ import annotations

import numpy as np

from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.scenario import Scenario

__all__ = ["AirspaceRenderer", "require_matplotlib"]


def require_matplotlib():  # type: ignore[no-untyped-def]
    """Import matplotlib lazily with an install hint."""
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "rendering needs matplotlib: pip install 'uas-sep-env[plot]'"
        ) from exc
    return matplotlib


class AirspaceRenderer:
    """Draws frames of one airspace into a reusable figure.

    Args:
        scenario: Routes to draw.
        sensing_range_m: Radius of the drawn sensing circles.
        human: Show an interactive window instead of rendering off-screen.
    """

    def __init__(self, scenario: Scenario, sensing_range_m: float, human: bool = False) -> None:
        require_matplotlib()
        self.human = human
        self.sensing_range_m = sensing_range_m
        if human:
            import matplotlib.pyplot as plt

            self._plt = plt
            plt.ion()
            self.fig, self.ax = plt.subplots(figsize=(7, 7))
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(7, 7), dpi=80)
            FigureCanvasAgg(self.fig)
            self.ax = self.fig.add_subplot()

    def draw(self, scenario: Scenario, position_m: np.ndarray, heading_rad: np.ndarray,
             active: np.ndarray, nmac_positions_m: np.ndarray, time_s: float,
             nmac_count: int) -> np.ndarray:
        """Draw one frame and return it as an ``(H, W, 3)`` uint8 array."""
        from matplotlib.patches import Circle, Polygon

        ax = self.ax
        ax.clear()
        for zone in getattr(scenario, "zones", ()):  # GNSS degradation zones, shaded by intensity
            style = {"color": "tab:orange", "alpha": 0.08 + 0.25 * zone.intensity, "lw": 0, "zorder": 0}
            if zone.shape == "circle":
                ax.add_patch(Circle(zone.center, zone.radius_m, **style))
            else:
                ax.add_patch(Polygon(zone.vertices, closed=True, **style))
        for route in scenario.routes:
            pts = np.asarray(route.waypoints)
            ax.plot(pts[:, 0], pts[:, 1], color="0.75", lw=1.5, zorder=1)
            ax.plot(pts[0, 0], pts[0, 1], "s", color="0.5", ms=4, zorder=1)
        flying = position_m[active.astype(bool)]
        hdg = heading_rad[active.astype(bool)]
        for p in flying:
            ax.add_patch(Circle(p, self.sensing_range_m, fill=False, lw=0.4, color="tab:blue", alpha=0.25))
        if len(flying):
            ax.quiver(flying[:, 0], flying[:, 1], np.cos(hdg), np.sin(hdg), color="tab:blue",
                      scale=40, width=0.004, zorder=3)
        for p in nmac_positions_m:
            ax.add_patch(Circle(p, NMAC_DISTANCE_M * 3, color="tab:red", alpha=0.5, zorder=4))
        ax.set_title(f"t = {time_s:.0f} s   flying = {len(flying)}   NMACs = {nmac_count}")
        ax.set_aspect("equal")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self._plt.pause(0.001)
        return frame

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)
