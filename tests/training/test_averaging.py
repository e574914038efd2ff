"""Weight averages of the last screened checkpoints as confirmation candidates."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from uas_sep_env.baselines.network import AttentionNetwork
from uas_sep_env.baselines.ppo import PPOPolicy, load_checkpoint, save_checkpoint

from uas_sep_env.apps.training import TrainConfig, train
from uas_sep_env.apps.training.averaging import (
    SNAPSHOTS_DIR,
    average_checkpoints,
    keep_snapshot,
    latest_snapshots,
)
from uas_sep_env.apps.training.run_files import checkpoint_iteration, iteration_checkpoint
from uas_sep_env.layout import ObservationLayout


def _saved(tmp_path, name: str, seed: int, embed_dim: int = 8):  # type: ignore[no-untyped-def]
    torch.manual_seed(seed)
    layout = ObservationLayout()
    actor, critic = AttentionNetwork(layout, 3, embed_dim, 2), AttentionNetwork(layout, 1, embed_dim, 2)
    return save_checkpoint(tmp_path / name, actor, critic, extra={"iteration": seed}), actor, critic


def test_average_is_the_entrywise_mean_of_actor_and_critic(tmp_path) -> None:  # type: ignore[no-untyped-def]
    saved = [_saved(tmp_path, f"c{i}.pt", i) for i in range(3)]
    out = average_checkpoints([s[0] for s in saved], tmp_path / "avg.pt", {"iteration": 2})
    actor, critic, meta = load_checkpoint(out)
    assert critic is not None and meta["averaged"] == ["c0.pt", "c1.pt", "c2.pt"] and meta["iteration"] == 2
    for name, value in actor.state_dict().items():
        expected = sum(s[1].state_dict()[name] for s in saved) / 3
        assert torch.allclose(value, expected, atol=1e-7), name
    for name, value in critic.state_dict().items():
        expected = sum(s[2].state_dict()[name] for s in saved) / 3
        assert torch.allclose(value, expected, atol=1e-7), name
    # The scaling buffer is the same in every checkpoint, and so in the average, bit for bit.
    assert torch.equal(actor.scale, saved[0][1].scale)
    # Not the newest checkpoint's weights: the average really moved them.
    assert not torch.equal(actor.head[0].weight, saved[-1][1].head[0].weight)


def test_average_refuses_one_checkpoint_and_mixed_shapes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    one, _, _ = _saved(tmp_path, "a.pt", 0)
    other, _, _ = _saved(tmp_path, "b.pt", 1, embed_dim=16)
    with pytest.raises(ValueError, match="at least 2"):
        average_checkpoints([one], tmp_path / "x.pt", {})
    with pytest.raises(ValueError, match="different network shapes"):
        average_checkpoints([one, other], tmp_path / "x.pt", {})


def test_keep_snapshot_keeps_the_newest(tmp_path) -> None:  # type: ignore[no-untyped-def]
    folder = tmp_path / "snaps"
    for iteration in (5, 10, 15, 20):
        keep_snapshot(folder, iteration, lambda path: path.write_text("x"), keep=3)
    assert [p.name for p in latest_snapshots(folder, 8)] == ["iter_000010.pt", "iter_000015.pt", "iter_000020.pt"]
    assert [p.name for p in latest_snapshots(folder, 2)] == ["iter_000015.pt", "iter_000020.pt"]


@pytest.mark.parametrize("iteration", [0, 7, 1101, 999_999, 1_234_567])
def test_a_checkpoints_iteration_is_read_back_from_its_name(tmp_path, iteration: int) -> None:  # type: ignore[no-untyped-def]
    path = iteration_checkpoint(tmp_path, iteration)
    assert path.parent == tmp_path and checkpoint_iteration(path) == iteration


def test_snapshots_are_ordered_by_iteration_past_six_digits(tmp_path) -> None:  # type: ignore[no-untyped-def]
    for iteration in (999_998, 999_999, 1_000_000):
        keep_snapshot(tmp_path, iteration, lambda path: path.write_text("x"), keep=2)
    assert [checkpoint_iteration(p) for p in latest_snapshots(tmp_path, 8)] == [999_999, 1_000_000]


@pytest.mark.parametrize("bad", [(1,), (4, 4), "4", (2.5,), (True,)])
def test_average_last_is_validated(bad) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises((ValueError, TypeError), match="average_last"):
        TrainConfig(average_last=bad)


def test_average_last_needs_the_confirmation() -> None:
    with pytest.raises(ValueError, match="confirm_candidates"):
        TrainConfig(average_last=(4,), confirm_candidates=0)
    assert TrainConfig(average_last=[4, 8]).average_last == (4, 8)  # JSON lists become tuples


def test_run_confirms_the_averages_and_may_choose_one(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    config = TrainConfig(num_envs=4, rollout_steps=16, iterations=8, eval_every=2, eval_episodes=2,
                         confirm_candidates=1, confirm_episodes=3, final_eval_episodes=0, minibatch_size=64,
                         embed_dim=16, num_heads=2, average_last=(2, 3, 9), out_dir=str(tmp_path / "run"),
                         progress=False)
    result = train(config, scenario=tiny_scenario, eval_scenario=tiny_scenario)
    out = tmp_path / "run"
    # Screens at 2, 4, 6, 8: the newest max(K) = 9 kept (all four); K = 9 has too few and is skipped.
    assert [p.name for p in latest_snapshots(out / SNAPSHOTS_DIR, 9)] == [
        f"iter_{i:06d}.pt" for i in (2, 4, 6, 8)]
    selection = json.loads((out / "run.json").read_text())["selection"]
    names = [c["checkpoint"] for c in selection["candidates"]]
    assert "candidates/average_last_002.pt" in names and "candidates/average_last_003.pt" in names
    assert not any("average_last_009" in n for n in names)
    average = load_checkpoint(out / "candidates" / "average_last_003.pt")[2]
    assert average["averaged"] == ["iter_000004.pt", "iter_000006.pt", "iter_000008.pt"]
    assert average["iteration"] == 8 and average["average_last"] == 3
    # The chosen candidate is the lowest confirmed score (ties: the later, then the first listed).
    best = min(enumerate(selection["candidates"]), key=lambda e: (e[1]["confirmed_score"], -e[1]["iteration"], e[0]))
    assert selection["chosen_iteration"] == best[1]["iteration"] == result.selection["chosen_iteration"]
    assert selection["chosen_checkpoint"] == best[1]["checkpoint"]
    chosen = load_checkpoint(out / best[1]["checkpoint"])[0].state_dict()
    for name, value in load_checkpoint(out / "best.pt")[0].state_dict().items():
        assert torch.equal(value, chosen[name])
    assert len(list(csv.DictReader((out / "selection.csv").open()))) == len(names)
    PPOPolicy.load(out / "candidates" / "average_last_002.pt")
