"""``uas-sep demo``: the main job in about a minute -- the shipped PPO under the paper's GNSS
adversary, with and without the runtime safety filters, hold speed as the reference.

Flies the same seeded episodes of the default scenario under five settings -- hold speed
(no control), the shipped PPO on nominal observations, the PPO under adversarial
degradation at ``R``, and the same with the observation filter and with the predictive
action filter (``R_max``) -- prints the
NMAC figures, and writes a two-panel PNG: NMAC/episode per setting, and where the NMACs of
each setting happened on the route map.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torchrl.envs import Compose, TransformedEnv

__all__ = ["run_demo", "DemoSetting"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoSetting:
    """One bar of the demo: a policy name and a stage stack."""

    label: str
    policy: str
    stack: object  # uas_sep_env.stages.stack.StageStack


def _settings(R: float, R_max: float) -> list[DemoSetting]:
    from uas_sep_env.stages.stack import StageStack

    return [
        DemoSetting("hold speed\n(no control)", "hold", StageStack()),
        DemoSetting("PPO\nnominal GNSS", "ppo", StageStack()),
        DemoSetting(f"PPO\nadversary R = {R:g}", "ppo", StageStack(threat="adversarial", R=R)),
        DemoSetting(f"PPO + obs. filter\nR_max {R_max:g}, R = {R:g}", "ppo",
                    StageStack(threat="adversarial", R=R, filter="observation", R_max=R_max)),
        DemoSetting(f"PPO + predictive\nR_max {R_max:g}, R = {R:g}", "ppo",
                    StageStack(threat="adversarial", R=R, filter="predictive", R_max=R_max)),
    ]


def _fly(setting: DemoSetting, episodes: int, seed: int) -> tuple[list, np.ndarray]:
    """Records of ``episodes`` seeded episodes and the ``(P, 2)`` positions of their NMACs."""
    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
    from uas_sep_env.apps.evaluation.runner import run_episodes
    from uas_sep_env.baselines.registry import make_policy
    from uas_sep_env.keys import NMAC_KEY

    base = UASSepTorchEnv(num_envs=episodes, validate_actions=False)
    transforms = [factory() for factory in setting.stack.transforms()]  # type: ignore[attr-defined]
    env = TransformedEnv(base, Compose(*transforms)) if transforms else base
    policy = make_policy(setting.policy, base.layout, seed=seed)
    points: list[np.ndarray] = []

    def observe(td, running: torch.Tensor) -> None:  # type: ignore[no-untyped-def]
        nmac = td.get(("next", *NMAC_KEY)).squeeze(-1) & running.unsqueeze(-1)
        if bool(nmac.any()):
            points.append(base.airspace.position_m[nmac].cpu().numpy())

    with torch.inference_mode():
        records, _ = run_episodes(env, base, policy, [seed + i for i in range(episodes)], observe=observe)
    return records, (np.concatenate(points) if points else np.zeros((0, 2)))


def run_demo(episodes: int = 3, seed: int = 0, R: float = 0.75, R_max: float = 0.7,
             out: str | Path = "outputs/demo.png", overwrite: bool = True) -> dict[str, dict[str, float]]:
    """Fly the five settings, print NMAC figures, write the picture to ``out`` (atomically; an
    existing file is replaced only with ``overwrite``, checked before any episode runs).

    Returns:
        ``setting label -> {"nmac_mean", "nmac_se", "min_sep_m", "delay_fraction"}``.
    """
    from uas_sep_env.adapters.render import require_matplotlib
    from uas_sep_env.scenario import default_scenario

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    from uas_sep_env.files import check_output

    require_matplotlib()
    check_output(out, "--out", overwrite)
    summary: dict[str, dict[str, float]] = {}
    maps: dict[str, np.ndarray] = {}
    print(f"default scenario (65 flights an episode), {episodes} seeded episodes per setting (seeds {seed}.."
          f"{seed + episodes - 1})")
    for setting in _settings(R, R_max):
        records, points = _fly(setting, episodes, seed)
        nmac = np.array([r.nmac_count for r in records], dtype=float)
        se = nmac.std(ddof=1) / math.sqrt(len(nmac)) if len(nmac) > 1 else float("nan")
        label = setting.label.replace("\n", " ")
        summary[label] = {"nmac_mean": float(nmac.mean()), "nmac_se": float(se),
                          "min_sep_m": float(np.mean([r.mean_min_separation_m for r in records])),
                          "delay_fraction": float(np.mean([r.mean_delay_fraction for r in records]))}
        maps[setting.label] = points
        print(f"  {label:58s} NMAC/episode {nmac.mean():6.2f} ± {se:4.2f} (SE)   mean min separation "
              f"{summary[label]['min_sep_m']:5.0f} m   delay {100 * summary[label]['delay_fraction']:+5.1f} %")
    _picture(summary, maps, default_scenario(), Path(out), episodes, overwrite)
    print(f"wrote {out}")
    return summary


def _picture(summary: dict[str, dict[str, float]], maps: dict[str, np.ndarray], scenario, out: Path,  # type: ignore[no-untyped-def]
             episodes: int, overwrite: bool = True) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from uas_sep_env.files import atomic_output

    colours = ["0.45", "tab:blue", "tab:red", "tab:green", "tab:purple"]
    fig = Figure(figsize=(14, 5.6), dpi=90)
    FigureCanvasAgg(fig)
    bars, routes = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.25]})
    labels = list(maps)
    means = [summary[label.replace("\n", " ")]["nmac_mean"] for label in labels]
    errors = [summary[label.replace("\n", " ")]["nmac_se"] for label in labels]
    bars.bar(range(len(labels)), means, yerr=[0 if math.isnan(e) else e for e in errors], color=colours,
             capsize=4)
    bars.set_xticks(range(len(labels)), labels, fontsize=7)
    bars.set_ylabel("NMAC / episode (mean ± SE)")
    bars.set_title(f"NMACs, {episodes} seeded episodes per setting")
    for x, m in enumerate(means):
        bars.annotate(f"{m:.2f}", (x, m), ha="center", va="bottom", fontsize=8)
    for route in scenario.routes:
        pts = np.asarray(route.waypoints)
        routes.plot(pts[:, 0], pts[:, 1], color="0.75", lw=1.2, zorder=1)
    for colour, label in zip(colours, labels, strict=True):
        p = maps[label]
        if len(p):
            total = round(summary[label.replace("\n", " ")]["nmac_mean"] * episodes)
            routes.scatter(p[:, 0], p[:, 1], s=16, color=colour, alpha=0.7, zorder=2,
                           label=f"{label.replace(chr(10), ' ')}: {total} NMACs")
    routes.legend(loc="upper right", fontsize=7, title="aircraft positions when an NMAC began",
                  title_fontsize=7)
    routes.set_aspect("equal")
    routes.set_xlabel("east (m)")
    routes.set_ylabel("north (m)")
    routes.set_title("NMAC locations on the route map")
    fig.tight_layout()
    with atomic_output(out, "--out", overwrite) as tmp:
        fig.savefig(tmp)
