"""Encounters for the plan kernels' regression test (``test_plan_kernel_regression.py``):
random pairs that reach the kernels' edge cases and the pairs of recorded rollouts, with the
outputs the kernels of commit 609afcf (the release before the speed-ups) gave on them.

Not a test module. ``python tests/filters/plan_kernel_cases.py`` rewrites
``data/plan_kernel_cases.npz`` with the outputs of the kernels now installed: run it only
when the definition of the filters changes (a speed-up must leave the file as it is).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from uas_sep_env.filters import plan_kernel

PATH = Path(__file__).parent / "data" / "plan_kernel_cases.npz"
HORIZONS = (1, 2, 13, 30, 120)
"""Horizons (s) every case is run at."""
PAIR_FIELDS = plan_kernel.PlanPairs._fields
RANDOM_CASES = 4
"""The first cases are random (:func:`random_pairs`), the others recorded (:func:`recorded_pairs`)."""


def random_pairs(seed: int, rows: int = 120) -> tuple[plan_kernel.PlanPairs, plan_kernel.PlanErrors]:
    """Random pairs (1-5 per row, sorted by row) with the kernels' edge cases: own speeds on,
    between and outside the envelope (a worst case may sit below 7.5 m/s), intruders flying
    the own velocity (no relative motion), positions with zero components, and rows whose
    pairs do not share one own speed (the kernels must not assume it)."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, 6, rows)
    row = np.repeat(np.arange(rows) * 2, counts)  # every other row has no pair
    q = row.shape[0]
    own_speed = np.repeat(rng.choice([rng.uniform(5.0, 38.0), 7.5, 36.0, 6.0, 20.0], rows), counts)
    own_heading = np.repeat(rng.uniform(-np.pi, np.pi, rows), counts)
    mixed = rng.random(q) < 0.05
    own_speed = np.where(mixed, rng.uniform(7.5, 36.0, q), own_speed)
    heading = rng.uniform(-np.pi, np.pi, q)
    speed = rng.uniform(7.5, 36.0, q)
    same = rng.random(q) < 0.1
    heading, speed = np.where(same, own_heading, heading), np.where(same, own_speed, speed)
    r = rng.normal(0.0, 400.0, (2, q)) * (rng.random((2, q)) > 0.05)
    ci, si, cj, sj = np.cos(own_heading), np.sin(own_heading), np.cos(heading), np.sin(heading)
    pairs = plan_kernel.PlanPairs(row.astype(np.int64), r[0], r[1], own_speed, speed, ci, si, cj, sj,
                                  rng.random(q) < 0.8)
    errors = plan_kernel.PlanErrors(rng.uniform(0.0, 200.0, q) * (rng.random(q) > 0.2),
                                    rng.uniform(0.0, 6.0, q) * (rng.random(q) > 0.2))
    return pairs, errors


def recorded_pairs(steps: tuple[int, ...] = (250, 400, 550), batch: int = 3
                   ) -> list[tuple[plan_kernel.PlanPairs, plan_kernel.PlanErrors]]:
    """The pairs the predictive filter's and the certified filter's kernels receive in a
    degraded rollout (adversarial, R = 0.5; random codes), at the given steps."""
    from torchrl.envs import Compose, TransformedEnv

    from uas_sep_env import UASSepTorchEnv
    from uas_sep_env.filters import GNSSDegradationTransform, PredictiveFilterTransform
    from uas_sep_env.keys import ACTION_KEY
    from uas_sep_env.stages import make_filter
    from uas_sep_env.stages.torchrl import StageTransform

    seen: dict[str, list] = {"predictive": [], "certified": []}
    predictive, certified = plan_kernel.predictive_rows, plan_kernel.certified_rows

    def spy_predictive(pairs, law, best, separation, worst):  # type: ignore[no-untyped-def]
        seen["predictive"].append(pairs)
        predictive(pairs, law, best, separation, worst)

    def spy_certified(pairs, errors, law, separation, plans, slack, backup):  # type: ignore[no-untyped-def]
        seen["certified"].append((pairs, errors))
        certified(pairs, errors, law, separation, plans, slack, backup)

    plan_kernel.predictive_rows, plan_kernel.certified_rows = spy_predictive, spy_certified
    try:
        env = TransformedEnv(UASSepTorchEnv(num_envs=batch, seed=5, validate_actions=False), Compose(
            GNSSDegradationTransform(R=0.5), PredictiveFilterTransform(R_max=0.5),
            StageTransform(make_filter("certified", 0.5))))
        td = env.reset()
        rng = torch.Generator().manual_seed(1)
        out = []
        for step in range(max(steps) + 1):
            td[ACTION_KEY] = torch.randint(0, 3, (batch, env.base_env.n_flights), generator=rng)
            td = env.step(td)["next"]
            if step in steps:
                certified_pairs, errors = seen["certified"][-1]
                out += [(seen["predictive"][-1], errors), (certified_pairs, errors)]
    finally:
        plan_kernel.predictive_rows, plan_kernel.certified_rows = predictive, certified
    return out


def cases() -> list[tuple[plan_kernel.PlanPairs, plan_kernel.PlanErrors]]:
    """Every case: the random ones, then the recorded ones."""
    return [random_pairs(seed, 100) for seed in range(RANDOM_CASES)] + recorded_pairs()


def run(pairs: plan_kernel.PlanPairs, errors: plan_kernel.PlanErrors, horizon: int
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(predictive "best", predictive "hold_action", certified slack, certified backup)``,
    each ``(R, 3)``, at ``horizon`` (s), separations 200 m and 100 m."""
    from uas_sep_env.filters.predictive import speed_law

    rows = int(pairs.row.max()) + 2 if pairs.row.shape[0] else 1
    law = speed_law(horizon)
    outputs = []
    for best in (True, False):
        worst = np.full((rows, 3), np.inf)
        plan_kernel.predictive_rows(pairs, law, best, 200.0, worst)
        outputs.append(worst)
    slack, backup = np.full((rows, 3), np.inf), np.ones((rows, 3), dtype=np.int64)
    plan_kernel.certified_rows(pairs, errors, law, 100.0, np.empty(plan_kernel.NUM_PLANS), slack, backup)
    return (*outputs, slack, backup)


def write() -> None:
    """Record every case's inputs and outputs at every horizon into :data:`PATH`."""
    arrays: dict[str, np.ndarray] = {}
    for c, (pairs, errors) in enumerate(cases()):
        for name, values in zip(PAIR_FIELDS, pairs, strict=True):
            arrays[f"{c}/{name}"] = values
        arrays[f"{c}/position_m"], arrays[f"{c}/speed_mps"] = errors
        for horizon in HORIZONS:
            for name, values in zip(("best", "hold_action", "certified", "backup"), run(pairs, errors, horizon),
                                    strict=True):
                arrays[f"{c}/{horizon}/{name}"] = values
    np.savez_compressed(PATH, **arrays)


def load() -> tuple[list[tuple[plan_kernel.PlanPairs, plan_kernel.PlanErrors]], dict[str, np.ndarray]]:
    """The recorded cases and their outputs (keys ``"{case}/{horizon}/{output}"``)."""
    with np.load(PATH) as data:
        arrays = dict(data)
    count = len({key.split("/")[0] for key in arrays})
    recorded = [(plan_kernel.PlanPairs(*(arrays[f"{c}/{name}"] for name in PAIR_FIELDS)),
                 plan_kernel.PlanErrors(arrays[f"{c}/position_m"], arrays[f"{c}/speed_mps"])) for c in range(count)]
    return recorded, arrays


if __name__ == "__main__":
    torch.set_num_threads(1)
    write()
    print(f"wrote {PATH} ({PATH.stat().st_size / 1e3:.0f} kB)")
