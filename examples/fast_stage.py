"""A new per-aircraft GNSS threat model in one file, run inside the simulator's sensing pass.

Each aircraft's receiver error walks at random: every second it moves by ``R sigma_m w`` per
axis (``w`` uniform in ``[-1, 1]``), held within the declared bound ``R kappa_p`` per axis,
from zero at the aircraft's first step. Every observer sees intruder ``j`` at ``rel~_ij +
e_j - e_i`` (one error per aircraft, the same for every observer).

The model subclasses :class:`~uas_sep_env.stages.threats._aircraft.AircraftErrorStage` and
writes three torch methods: ``_restart`` (fresh state of the rows that restart), ``_advance``
(the state one step later) and ``errors`` (the per-aircraft errors). That is the reference;
it is also all the sensing pass needs: given to the simulator (``stages=[RandomWalk(0.5)]``)
the model advances its state once per step before the pass, and the pass writes every pair
already degraded (``rel~ + e_j - e_i``), so no torch code runs over the ``(B, N, K)`` rows.
Behind anything else (a wrapper of yours) the same class runs after the step, with the same
results bit for bit (``tests/stages/test_fast_stage.py``). A model whose advance is costly
can override ``_pass_kernel`` with one call of a compiled function
(``uas_sep_env/stages/threats/gauss_markov.py`` does). Run::

    python examples/fast_stage.py            # 200 steps at B = 64, in the pass
    python examples/fast_stage.py --smoke    # 20 steps (CI)
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.stages import Margins, StageContext, register_stage
from uas_sep_env.stages.threats._aircraft import AircraftErrorStage, check_physical, row_value


@register_stage("random_walk", example={"R": 0.5})
class RandomWalk(AircraftErrorStage):
    """Per-aircraft random-walk GNSS position error, within ``R kappa_p`` per axis.

    Args:
        R: Intensity in [0, 1] (number or per-row ``(B,)`` tensor).
        sigma_m: Step per second at ``R = 1`` (m, in [0, 100]; default 3).
        bounds, layout, seed: As for every stage.
    """

    needs_truth = False

    def __init__(self, R: Any, *, sigma_m: float = 3.0, bounds: GNSSBounds = PAPER_BOUNDS, layout: Any = None,
                 seed: int | None = None) -> None:
        super().__init__(R, bounds=bounds, layout=layout, seed=seed)
        self.sigma_m = check_physical(sigma_m, "sigma_m", 0.0, 100.0, "m")
        self._record(R=self.R, sigma_m=self.sigma_m, bounds=self.bounds)
        self.walk: torch.Tensor | None = None  # (B, N, 2) m

    def margins(self) -> Margins:  # a relative position moves by two errors: <= 2 R kappa_p
        return Margins(position_m=2.0 * self.R_max * self.bounds.kappa_pos_m)

    def _allocate(self, ctx: StageContext) -> None:
        self.walk = ctx.observation.new_zeros(ctx.batch, ctx.num_aircraft, 2)

    def _restart(self, rows: torch.Tensor, ctx: StageContext) -> None:
        assert self.walk is not None
        self.walk = self.masked(rows, torch.zeros_like(self.walk), self.walk)

    def _advance(self, rows: torch.Tensor, dt_s: torch.Tensor, ctx: StageContext) -> None:
        assert self.walk is not None and ctx.step is not None
        w = 2.0 * self.draw_uniform(ctx, ctx.step.view(-1, 1, 1), axes=2) - 1.0
        bound = row_value(self.R, ctx, 2) * self.bounds.kappa_pos_m
        moved = torch.clamp(self.walk + row_value(self.R, ctx, 2) * self.sigma_m * w, -bound, bound)
        self.walk = self.masked(rows, moved, self.walk)

    def errors(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        assert self.walk is not None
        return {"position_error": self.walk}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="20 steps (CI)")
    args = parser.parse_args()
    from uas_sep_env.adapters.envs.vector_env import UASSepVectorEnv

    envs = UASSepVectorEnv(64, stages=[RandomWalk(0.5)])
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    steps = 20 if args.smoke else 200
    for _ in range(steps):
        envs.step(rng.integers(0, 3, (64, envs.airspace.n_flights)))
    print(f"{steps} steps at B = 64; stages the sensing pass applies: {envs.airspace.stages.in_pass}")


if __name__ == "__main__":
    main()
