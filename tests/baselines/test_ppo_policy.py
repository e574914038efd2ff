"""The attention network: shapes, masking, scaling from the layout, checkpoints."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from uas_sep_env.baselines.network import ActiveRows, AttentionNetwork
from uas_sep_env.baselines.ppo import (
    CheckpointError,
    PPOPolicy,
    load_checkpoint,
    make_networks,
    save_checkpoint,
    shipped_checkpoint_path,
)

from uas_sep_env.layout import ObservationLayout

LAYOUT = ObservationLayout()


def _random_obs(n: int, seed: int, valid_slots: int) -> torch.Tensor:
    """Rows with ``valid_slots`` valid intruders each (physical-unit magnitudes)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.zeros(n, LAYOUT.size)
    obs[:, LAYOUT.own_index("speed")] = 7.5 + 28 * torch.rand(n, generator=g)
    obs[:, LAYOUT.own_index("heading")] = (torch.rand(n, generator=g) - 0.5) * 6.28
    obs[:, LAYOUT.own_index("distance_to_goal")] = 10_000 * torch.rand(n, generator=g)
    for k in range(valid_slots):
        for name, lo, hi in (
            ("rel_east", -700, 700),
            ("rel_north", -700, 700),
            ("speed", 7.5, 36),
            ("heading", -3.1, 3.1),
        ):
            obs[:, LAYOUT.intruder_column(k, name)] = lo + (hi - lo) * torch.rand(n, generator=g)
        obs[:, LAYOUT.intruder_column(k, "valid")] = 1.0
    return obs


def test_shapes() -> None:
    actor, critic = make_networks(LAYOUT, embed_dim=32, num_heads=4)
    obs = _random_obs(12, 0, 3).reshape(2, 6, LAYOUT.size)
    assert actor(obs).shape == (2, 6, 3)
    assert critic(obs).shape == (2, 6, 1)
    active = torch.tensor([[True, False, True, True, False, False]] * 2)
    out = ActiveRows(actor)(obs, active)
    assert out.shape == (2, 6, 3) and (out[~active] == 0).all()
    torch.testing.assert_close(out[active], actor(obs[active]))


def test_scale_comes_from_layout() -> None:
    net = AttentionNetwork(LAYOUT, 3)
    assert torch.equal(net.scale, torch.as_tensor(LAYOUT.scale()))


@settings(max_examples=25, deadline=None)
@given(
    valid=st.integers(0, LAYOUT.num_intruders - 1),
    seed=st.integers(0, 10_000),
    junk=st.sampled_from([0.0, 1e6, -1e6, float("nan"), float("inf")]),
)
def test_invalid_slot_contents_never_change_the_output(valid: int, seed: int, junk: float) -> None:
    torch.manual_seed(0)
    net = AttentionNetwork(LAYOUT, 3)
    obs = _random_obs(5, seed, valid)
    reference = net(obs)
    tampered = obs.clone()
    for k in range(valid, LAYOUT.num_intruders):
        for name in ("rel_east", "rel_north", "speed", "heading"):
            tampered[:, LAYOUT.intruder_column(k, name)] = junk
    out = net(tampered)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, reference, rtol=0, atol=0)


def _dense_reference(net: AttentionNetwork, obs: torch.Tensor) -> torch.Tensor:
    """The attention written row by row with an ordinary softmax (the math the sparse
    segment softmax of ``forward`` must reproduce)."""
    own, pairs, owner, valid = net.features(obs)
    h, d = net.num_heads, net.embed_dim // net.num_heads
    own_emb = net.own_encoder(own)
    pair_emb = net.intruder_encoder(pairs)
    q = net.query(own_emb).unflatten(-1, (h, d))
    k = net.key(pair_emb).unflatten(-1, (h, d))
    v = net.value(pair_emb).unflatten(-1, (h, d))
    attended = torch.zeros(own.shape[0], h, d)
    for row in range(own.shape[0]):
        mine = owner == row
        if mine.any():
            w = torch.softmax((q[row] * k[mine]).sum(-1) / d**0.5, dim=0)  # (V_row, H)
            attended[row] = (w.unsqueeze(-1) * v[mine]).sum(0)
    count = valid.sum(-1, keepdim=True).float() / valid.shape[-1]
    return net.head(torch.cat([own_emb, attended.flatten(-2), count], dim=-1))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), rows=st.integers(1, 9))
def test_sparse_attention_equals_a_dense_softmax_and_ignores_slot_order(seed: int, rows: int) -> None:
    torch.manual_seed(seed)
    net = AttentionNetwork(LAYOUT, 3, embed_dim=16, num_heads=4)
    obs = _random_obs(rows, seed, LAYOUT.num_intruders)
    g = torch.Generator().manual_seed(seed)
    holes = torch.rand(rows, LAYOUT.num_intruders, generator=g) < 0.6  # scattered, not a prefix
    for k in range(LAYOUT.num_intruders):
        obs[holes[:, k], LAYOUT.intruder_column(k, "valid")] = 0.0
    with torch.no_grad():
        out = net(obs)
        torch.testing.assert_close(out, _dense_reference(net, obs), rtol=1e-5, atol=1e-5)
        # Each row on its own gives the same output (no leakage between rows) ...
        alone = torch.cat([net(obs[i : i + 1]) for i in range(rows)])
        torch.testing.assert_close(out, alone, rtol=1e-5, atol=1e-5)
        # ... and so does any permutation of the intruder slots.
        perm = torch.randperm(LAYOUT.num_intruders, generator=g)
        own, intr = LAYOUT.split(obs)
        shuffled = torch.cat([own, intr[:, perm].flatten(-2)], dim=-1)
        torch.testing.assert_close(net(shuffled), out, rtol=1e-5, atol=1e-5)


def test_valid_slot_contents_do_change_the_output() -> None:
    torch.manual_seed(0)
    net = AttentionNetwork(LAYOUT, 3)
    obs = _random_obs(4, 1, 2)
    moved = obs.clone()
    moved[:, LAYOUT.intruder_column(0, "rel_east")] += 100.0
    assert not torch.allclose(net(obs), net(moved))


def test_no_intruder_is_finite_and_gradients_are_finite() -> None:
    net = AttentionNetwork(LAYOUT, 3)
    obs = _random_obs(6, 2, 0)
    out = net(obs)
    out.sum().backward()
    assert torch.isfinite(out).all()
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_network_rejects_bad_arguments() -> None:
    with pytest.raises(TypeError):
        AttentionNetwork("layout", 3)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        AttentionNetwork(LAYOUT, 3, embed_dim=30, num_heads=4)
    with pytest.raises(ValueError, match="last dimension"):
        AttentionNetwork(LAYOUT, 3)(torch.zeros(2, 10))


def test_deterministic_and_sampled_modes() -> None:
    actor, _ = make_networks(LAYOUT)
    obs = _random_obs(50, 3, 4).numpy()
    det = PPOPolicy(actor, deterministic=True)
    assert np.array_equal(det(obs), det(obs))
    a, b = (
        PPOPolicy(actor, deterministic=False, seed=5),
        PPOPolicy(actor, deterministic=False, seed=5),
    )
    assert np.array_equal(a(obs), b(obs))


def test_save_load_round_trip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    actor, critic = make_networks(LAYOUT, embed_dim=32)
    path = save_checkpoint(tmp_path / "p.pt", actor, critic, extra={"note": "x", "steps": 3})
    policy = PPOPolicy.load(path, layout=LAYOUT)
    obs = _random_obs(10, 4, 5)
    torch.testing.assert_close(policy.network(obs), actor(obs))
    torch.testing.assert_close(policy.critic(obs), critic(obs))
    assert policy.metadata["note"] == "x" and policy.metadata["steps"] == 3
    # weights-only loading works with plain torch.load
    assert isinstance(torch.load(path, weights_only=True), dict)


def test_layout_mismatch_is_a_clear_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    actor, critic = make_networks(LAYOUT, embed_dim=32)
    path = save_checkpoint(tmp_path / "p.pt", actor, critic)
    with pytest.raises(CheckpointError, match="observation layout"):
        load_checkpoint(path, ObservationLayout(num_intruders=4))
    with pytest.raises(CheckpointError, match="observation layout"):
        load_checkpoint(path, ObservationLayout(sensing_range_m=500.0))
    # A different route-length bound is not a mismatch (the trained scaling is kept).
    load_checkpoint(path, ObservationLayout(max_distance_to_goal_m=9_000.0))


def test_version_mismatch_is_a_clear_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    actor, critic = make_networks(LAYOUT, embed_dim=32)
    path = save_checkpoint(tmp_path / "p.pt", actor, critic)
    payload = torch.load(path, weights_only=True)
    payload["format"] = 99
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="format version"):
        load_checkpoint(path)


def test_tampered_weights_are_rejected(tmp_path) -> None:  # type: ignore[no-untyped-def]
    actor, critic = make_networks(LAYOUT, embed_dim=32)
    path = save_checkpoint(tmp_path / "p.pt", actor, critic)
    payload = torch.load(path, weights_only=True)
    key = next(iter(payload["actor"]))
    payload["actor"][key] = payload["actor"][key] + 1.0
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="digest"):
        load_checkpoint(path)


class _Evil:
    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (print, ("this must never run",))


def test_pickled_code_and_garbage_are_rejected(tmp_path) -> None:  # type: ignore[no-untyped-def]
    evil = tmp_path / "evil.pt"
    buffer = io.BytesIO()
    torch.save({"format": 1, "payload": _Evil()}, buffer)
    evil.write_bytes(buffer.getvalue())
    with pytest.raises(CheckpointError, match="weights-only"):
        load_checkpoint(evil)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint at all" * 10)
    with pytest.raises(CheckpointError):
        load_checkpoint(garbage)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not a uas-sep-env"):
        load_checkpoint(other)


@pytest.mark.skipif(not shipped_checkpoint_path().is_file(), reason="no shipped checkpoint yet")
def test_shipped_checkpoint_loads_for_the_default_env() -> None:
    from uas_sep_env.envs.torchrl_env import UASSepTorchEnv

    env = UASSepTorchEnv(num_envs=1)
    policy = PPOPolicy.load(shipped_checkpoint_path(), layout=env.layout)
    td = policy(env.reset())
    assert td.get(("agents", "action")).shape == (1, env.n_flights)
