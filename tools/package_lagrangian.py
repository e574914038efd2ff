"""Ship a PPO-Lagrangian run's best.pt as uas_sep_env/checkpoints/ppo_lagrangian.pt with its
metadata (lineage, config, screens, confirmation, multiplier trace). One-off packaging
script; usage: python tools/package_lagrangian.py RUN_DIR [ABANDONED_JSON]."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
import sys
from pathlib import Path

import torch
from uas_sep_env.baselines.ppo import load_checkpoint


def main(run_dir: str, abandoned: str | None = None) -> None:
    run = Path(run_dir)
    meta = json.loads((run / "run.json").read_text())
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    dest = Path("uas_sep_env/checkpoints/ppo_lagrangian.pt")
    shutil.copyfile(run / "best.pt", dest)
    payload = torch.load(dest, map_location="cpu", weights_only=True)
    _, _, extra = load_checkpoint(dest)
    selection = meta["selection"]
    candidates = []
    for c in selection["candidates"]:
        res = c["results"]
        candidates.append({
            "iteration": c["iteration"], "checkpoint": c["checkpoint"], "screen_score": c["screen_score"],
            "confirmed_score": c["confirmed_score"],
            "nmac_per_episode": {k: v["nmac_count"] for k, v in res.items()},
            "completed_fraction": {k: v["completed_fraction"][0] for k, v in res.items()},
            "mean_delay_fraction": {k: v["mean_delay_fraction"][0] for k, v in res.items()},
        })
    trace = [{"iteration": int(r["iteration"]), "lagrange_multiplier": float(r["lagrange_multiplier"]),
              "train_episode_cost": None if r["train_episode_cost"] in ("", "nan") else float(r["train_episode_cost"]),
              "train_episodes": int(r["train_episodes"]) if r["train_episodes"] else 0}
             for r in rows]
    ended = [t for t in trace if t["train_episode_cost"] is not None]

    def window(items: list[dict], key: str) -> float | None:
        total = sum(t["train_episodes"] for t in items)
        return sum(t[key] * t["train_episodes"] for t in items) / total if total else None

    screens = [{"iteration": int(r["iteration"]), "nominal": float(r["eval_nmac_per_episode"]),
                "R1": float(r["eval_R1_nmac_per_episode"]), "R0.5": float(r["eval_R0.5_nmac_per_episode"]),
                "score": float(r["screen_score"])} for r in rows if r["screen_score"] not in ("", None)]
    out = {
        "checkpoint": dest.name,
        "description": "Shared attention policy trained by `uas-sep train --cost-limit` (PPO-Lagrangian: learned "
                       "multiplier on the episode NMAC cost, cost critic beside the value critic) under "
                       "R-contamination GNSS degradation on half the rows, warm-started from ppo_nominal.pt; "
                       "see docs/safe_rl.md",
        "format": payload["format"],
        "package_version": payload.get("package_version"),
        "layout": payload["layout"],
        "network": payload["network"],
        "digest_sha256": payload["digest"],
        "file_sha256": hashlib.sha256(dest.read_bytes()).hexdigest(),
        "lagrangian": {
            "cost_limit": meta["config"]["cost_limit"],
            "cost": "team NMACCost (an NMAC that begins costs 1): episode cost = NMAC count",
            "measured_on": meta["lagrangian"]["measured_on"],
            "multiplier_at_selected_checkpoint": extra.get("lagrangian", {}).get("multiplier"),
            "final_multiplier": meta["lagrangian"]["final_multiplier"],
            "train_episode_cost_first_quarter": window(ended[: max(1, len(ended) // 4)], "train_episode_cost"),
            "train_episode_cost_last_quarter": window(ended[-max(1, len(ended) // 4):], "train_episode_cost"),
            "multiplier_trace_every_10": [t for t in trace if t["iteration"] % 10 == 0 or t is trace[-1]],
        },
        "selected_at": {"stage": 1, "iteration": selection["chosen_iteration"]},
        "selection": {k: v for k, v in selection.items() if k != "candidates"},
        "lineage": [{
            "stage": 1, "out_dir": str(run), "command": "see docs/safe_rl.md",
            "config": meta["config"], "iterations": meta["iterations"], "frames": meta["frames"],
            "wall_time_s": meta["wall_time_s"], "screen": meta["screen"], "screens": screens,
            "confirmation_candidates": candidates,
        }],
        "total_training_wall_time_s": meta["wall_time_s"],
    }
    if abandoned:
        out["abandoned_runs"] = json.loads(Path(abandoned).read_text())
    dest.with_suffix(".json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: out[k] for k in ("selected_at", "selection")}, indent=1))
    print(json.dumps({k: v for k, v in out["lagrangian"].items() if k != "multiplier_trace_every_10"}, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:])
