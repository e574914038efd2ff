"""``uas-sep demo``: fly a non-learned policy on ``UASSep-v0``, print NMAC figures, draw them."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

__all__ = ["run_demo"]

logger = logging.getLogger(__name__)


def _policy_actions(name: str, env: gym.Env, rng: np.random.Generator) -> np.ndarray:
    n = env.action_space.shape[0]
    if name == "hold":
        return np.ones(n, dtype=np.int64)
    return rng.integers(0, 3, size=n, dtype=np.int64)


def run_demo(episodes: int = 3, seed: int = 0, policy: str = "hold",
             out: str | Path = "outputs/demo.png", snapshot_time_s: float = 600.0) -> list[dict]:
    """Fly ``episodes`` seeded episodes of the default scenario and report NMAC statistics.

    Prints one line per episode and a mean with standard error, and writes a two-panel PNG
    to ``out``: a rendered snapshot of the first episode and the map of every NMAC.

    Returns:
        The per-episode ``episode_stats`` dicts.
    """
    import uas_sep_env  # noqa: F401  (registers UASSep-v0)
    from uas_sep_env.render import require_matplotlib

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = gym.make("UASSep-v0", render_mode="rgb_array")
    rng = np.random.default_rng(seed)
    records, nmac_points, snapshot = [], [], None
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(_policy_actions(policy, env, rng))
            pairs = info["nmac_pairs"]
            if len(pairs):
                nmac_points.extend(info["positions_m"][pairs].mean(axis=1))
            if snapshot is None and info["time_s"] >= snapshot_time_s:
                snapshot = env.render()
            done = terminated or truncated
        stats = info["episode_stats"]
        records.append(stats)
        print(f"episode {k} (seed {seed + k}): NMAC {stats['nmac_count']:3d}  "
              f"mean min separation {stats['mean_min_separation_m']:6.1f} m  "
              f"completed {stats['flights_completed']}/{stats['flights_total']}  "
              f"mean delay {stats['mean_delay_s']:+.1f} s")
    nmacs = np.array([r["nmac_count"] for r in records], dtype=float)
    se = nmacs.std(ddof=1) / math.sqrt(len(nmacs)) if len(nmacs) > 1 else float("nan")
    print(f"{policy} policy over {episodes} episodes: NMAC/episode {nmacs.mean():.2f} ± {se:.2f} (SE)")

    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 6), dpi=90)
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    if snapshot is not None:
        left.imshow(snapshot)
    left.set_axis_off()
    left.set_title(f"episode 0 at t = {snapshot_time_s:.0f} s")
    scenario = env.unwrapped.airspace.scenarios[0]
    for route in scenario.routes:
        pts = np.asarray(route.waypoints)
        right.plot(pts[:, 0], pts[:, 1], color="0.6", lw=1.5)
        right.annotate(route.name, pts[0], fontsize=7, color="0.3")
    if nmac_points:
        p = np.asarray(nmac_points)
        right.scatter(p[:, 0], p[:, 1], s=18, color="tab:red", alpha=0.6, label="NMAC")
        right.legend(loc="upper right")
    right.set_aspect("equal")
    right.set_xlabel("east (m)")
    right.set_ylabel("north (m)")
    right.set_title(f"{len(nmac_points)} NMACs in {episodes} episodes ({policy} policy)")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"wrote {out}")
    env.close()
    return records
