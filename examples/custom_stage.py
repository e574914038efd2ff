"""A new GNSS threat model in one file: a constant position bias per aircraft.

Each aircraft's receiver has a fixed bias (east, north) for the whole episode, uniform in
``[-R kappa_p, R kappa_p]`` per axis. Every observer sees intruder ``j`` displaced by ``j``'s
bias and measures relative positions from its *own* biased position, so observer ``i`` sees
``rel = (p_j + b_j) - (p_i + b_i)``: one error per aircraft, consistent across observers
(the intruder ids say which aircraft fills which slot). The stage has per-row state (the
biases), restarted by ``reset(rows)`` when the env restarts rows, and draws from the env's
episode keys, so it is reproducible per row whatever the batching.

Registering it is all it takes for it to work in every adapter (Gymnasium wrapper, vector
wrapper, TorchRL transform), by name from ``GNSSDegradation(env, R, model="constant_bias")``,
and in the shared test battery. Run::

    python examples/custom_stage.py            # 5,000 intruder observations compared with no bias
    python examples/custom_stage.py --smoke    # 50 (CI)
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.params import check_parameter, parameter_max
from uas_sep_env.rng import combine, uniform
from uas_sep_env.stages import Margins, ObservationStage, StageContext, register_stage, stage_names


@register_stage("constant_bias", example={"R": 0.5})
class ConstantBias(ObservationStage):
    """Per-aircraft constant GNSS position bias, uniform in ``[-R kappa_p, R kappa_p]``.

    Args:
        R: Intensity in [0, 1] (number or per-row tensor).
        bounds: ``kappa`` (only ``kappa_pos_m`` is used).
        layout, seed: As for every stage.
    """

    role = "threat"
    random = True

    def __init__(self, R: Any, *, bounds: GNSSBounds = PAPER_BOUNDS, layout=None, seed=None) -> None:  # type: ignore[no-untyped-def]
        super().__init__(layout, seed)
        self.R = check_parameter(R, "R", "unit")
        self.bounds = GNSSBounds.coerce(bounds)
        self._record(R=self.R, bounds=self.bounds)
        self.bias: torch.Tensor | None = None  # (B, N, 2) metres, per aircraft

    def margins(self) -> Margins:
        # A relative position moves by the difference of two biases: up to 2 R kappa_p.
        return Margins(position_m=2.0 * parameter_max(self.R) * self.bounds.kappa_pos_m)

    def reset(self, rows: torch.Tensor, ctx: StageContext) -> None:
        b, n = ctx.batch, ctx.num_aircraft
        if self.bias is None or self.bias.shape[:2] != (b, n):
            self.bias = torch.zeros(b, n, 2, dtype=ctx.observation.dtype, device=ctx.device)
        # One draw per (episode, aircraft, axis): uniform in [-1, 1), from the episode key.
        key = combine(ctx.episode_key, self.stream_salt).view(b, 1, 1)
        aircraft = torch.arange(n, device=ctx.device).view(1, n, 1)
        axis = torch.arange(2, device=ctx.device).view(1, 1, 2)
        fresh = uniform(key, aircraft, axis, dtype=self.bias.dtype) * 2.0 - 1.0
        self.bias = torch.where(rows.view(b, 1, 1), fresh, self.bias)

    def transform(self, ctx: StageContext) -> torch.Tensor:
        assert self.bias is not None, "reset() first"
        ids = ctx.require_ids(type(self).__name__)
        pairs = ctx.pairs()
        rate = pairs.pair_parameter(self.R, "R") * self.bounds.kappa_pos_m
        n = ctx.num_aircraft
        batch_row = pairs.group
        observer = pairs.row - batch_row * n
        intruder = ids.reshape(-1, ids.shape[-1])[pairs.row, pairs.slot]
        bias = self.bias.reshape(-1, 2)
        own_bias = bias[batch_row * n + observer]
        intruder_bias = bias[batch_row * n + intruder]
        out = ctx.observation.clone()
        flat = out.view(-1, ctx.layout.size)
        base = ctx.layout.own_size + pairs.slot * ctx.layout.intruder_size
        for axis, name in enumerate(("rel_east", "rel_north")):
            column = base + ctx.layout.intruder_index(name)
            flat[pairs.row, column] += rate * (intruder_bias[:, axis] - own_bias[:, axis])
        return out


def run(min_observations: int, max_steps: int = 600) -> int:
    """Fly both envs until ``min_observations`` intruder slots were seen by both (the traffic
    needs a while to meet), compare their relative positions, and check the bias stays within
    its bound ``2 R kappa_p``. Returns the exit status (1 if the check fails)."""
    from uas_sep_env.wrappers import GNSSDegradation

    assert "constant_bias" in stage_names("threat")
    clean = gym.make("UASSep-v0")
    biased = GNSSDegradation(gym.make("UASSep-v0"), R=1.0, model="constant_bias")
    o_clean, i_clean = clean.reset(seed=0)
    o_biased, i_biased = biased.reset(seed=0)
    layout = clean.unwrapped.layout
    bound = 2 * 1.0 * PAPER_BOUNDS.kappa_pos_m
    worst, seen, steps = 0.0, 0, 0
    hold = np.ones(clean.action_space.shape, dtype=np.int64)
    while seen < min_observations and steps < max_steps:
        o_clean, _, _, _, i_clean = clean.step(hold)
        o_biased, _, _, _, i_biased = biased.step(hold)
        steps += 1
        same = i_clean["intruder_ids"] == i_biased["intruder_ids"]  # (N, K): the same aircraft in the slot
        for k in range(layout.num_intruders):
            valid = (o_clean["observation"][:, layout.intruder_column(k, "valid")] == 1) & same[:, k]
            for name in ("rel_east", "rel_north"):
                col = layout.intruder_column(k, name)
                error = np.abs(o_biased["observation"][valid, col] - o_clean["observation"][valid, col])
                worst = max(worst, float(error.max(initial=0.0)))
            seen += int(valid.sum())
    ok = seen > 0 and 0.0 < worst <= bound + 1e-3
    print(f"{seen} intruder observations over {steps} steps: largest relative-position error {worst:.1f} m "
          f"(bound 2 R kappa_p = {bound:.0f} m); {'OK' if ok else 'FAILED'}; space respected: "
          f"{biased.observation_space.contains(o_biased)}")
    return 0 if ok else 1


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="until 50 intruder observations (CI)")
    raise SystemExit(run(50 if parser.parse_args().smoke else 5000))
