"""The attention network: shapes, masking, scaling from the layout, checkpoints."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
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
    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv

    env = UASSepTorchEnv(num_envs=1)
    policy = PPOPolicy.load(shipped_checkpoint_path(), layout=env.layout)
    td = policy(env.reset())
    assert td.get(("agents", "action")).shape == (1, env.n_flights)


# ---------------------------------------------------------------------- crafted payloads
def _valid_payload(tmp_path) -> dict:  # type: ignore[no-untyped-def]
    actor, critic = make_networks(LAYOUT, embed_dim=8, num_heads=2)
    return torch.load(save_checkpoint(tmp_path / "valid.pt", actor, critic), weights_only=True)


def _resealed(payload: dict) -> dict:
    """The payload with its digest recomputed (unless the digest itself was crafted), so that
    loading gets past the digest check."""
    from uas_sep_env.baselines.ppo import state_digest

    if not isinstance(payload.get("digest"), str):
        return payload
    try:
        payload["digest"] = state_digest({**{f"actor.{k}": v for k, v in payload["actor"].items()},
                                     **{f"critic.{k}": v for k, v in payload["critic"].items()}})
    except Exception:  # noqa: BLE001 - a payload crafted past what the digest can hash
        pass
    return payload


def _set(path: tuple, value):  # type: ignore[no-untyped-def]
    def apply(p: dict) -> None:
        target = p
        for key in path[:-1]:
            target = target[key]
        if value is _DELETE:
            del target[path[-1]]
        else:
            target[path[-1]] = value(target[path[-1]]) if callable(value) else value
    return apply


_DELETE = object()
_FIRST_ACTOR_KEY = "own_encoder.0.weight"

CRAFTED = {
    "format is a tensor": _set(("format",), torch.ones(3)),
    "format is True": _set(("format",), True),
    "layout missing": _set(("layout",), _DELETE),
    "layout is a list": _set(("layout",), [1, 2]),
    "layout lacks num_intruders": _set(("layout", "num_intruders"), _DELETE),
    "num_intruders is a string": _set(("layout", "num_intruders"), "8"),
    "num_intruders is a float": _set(("layout", "num_intruders"), 8.7),
    "num_intruders is huge": _set(("layout", "num_intruders"), 10**9),
    "sensing range is NaN": _set(("layout", "sensing_range_m"), float("nan")),
    "sensing range is a tensor": _set(("layout", "sensing_range_m"), torch.zeros(2)),
    "features are not names": _set(("layout", "own_features"), [1, 2, 3]),
    "max distance to goal is inf": _set(("layout_max_distance_to_goal_m",), float("inf")),
    "network is a list": _set(("network",), [64, 4]),
    "network lacks embed_dim": _set(("network", "embed_dim"), _DELETE),
    "embed_dim is a string": _set(("network", "embed_dim"), "8"),
    "embed_dim is huge": _set(("network", "embed_dim"), 2**40),
    "embed_dim is negative": _set(("network", "embed_dim"), -8),
    "num_heads does not divide": _set(("network", "num_heads"), 3),
    "actor is a list": _set(("actor",), [torch.zeros(2)]),
    "actor is empty": _set(("actor",), {}),
    "actor weight is a number": _set(("actor", _FIRST_ACTOR_KEY), 1.5),
    "actor weight has another shape": _set(("actor", _FIRST_ACTOR_KEY), lambda t: torch.zeros(t.shape[0] + 1, 2)),
    "actor weight is 0-d": _set(("actor", _FIRST_ACTOR_KEY), torch.tensor(1.0)),
    "actor weight is int64": _set(("actor", _FIRST_ACTOR_KEY), lambda t: t.to(torch.int64)),
    "actor weight is bfloat16": _set(("actor", _FIRST_ACTOR_KEY), lambda t: t.to(torch.bfloat16)),
    "actor weight is sparse": _set(("actor", _FIRST_ACTOR_KEY), lambda t: t.to_sparse()),
    "actor weight is NaN": _set(("actor", _FIRST_ACTOR_KEY), lambda t: torch.full_like(t, float("nan"))),
    "actor has an extra tensor": _set(("actor", "extra.weight"), torch.zeros(2)),
    "actor key is not a string": _set(("actor", 7), torch.zeros(2)),
    "critic is a string": _set(("critic",), "none"),
    "critic lacks a tensor": _set(("critic", _FIRST_ACTOR_KEY), _DELETE),
    "digest is a tensor": _set(("digest",), torch.zeros(4)),
    "extra is a list": _set(("extra",), [1, 2]),
    "package version is a tensor": _set(("package_version",), torch.zeros(1)),
}


@pytest.mark.parametrize("name", sorted(CRAFTED))
def test_crafted_payloads_raise_checkpoint_error(tmp_path, name: str) -> None:  # type: ignore[no-untyped-def]
    payload = _valid_payload(tmp_path)
    CRAFTED[name](payload)
    path = tmp_path / "crafted.pt"
    torch.save(_resealed(payload), path)
    with pytest.raises(CheckpointError, match=str(path)):
        load_checkpoint(path, LAYOUT if "layout" not in name else None)


_ODD = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True), st.text(max_size=5),
    st.lists(st.integers(0, 9), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.builds(lambda shape, dtype: torch.zeros(shape, dtype=dtype),
              st.lists(st.integers(0, 3), max_size=3).map(tuple),
              st.sampled_from([torch.float32, torch.float64, torch.int64, torch.bool, torch.float16])),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_crafted_payload_loads_or_raises_checkpoint_error(tmp_path, data) -> None:  # type: ignore[no-untyped-def]
    payload = _valid_payload(tmp_path)
    for _ in range(data.draw(st.integers(1, 3), label="changes")):
        section = data.draw(st.sampled_from(sorted(payload)), label="section")
        if isinstance(payload[section], dict) and payload[section] and data.draw(st.booleans(), label="deep"):
            key = data.draw(st.sampled_from(sorted(payload[section], key=str)), label="key")
            target = payload[section]
        else:
            key, target = section, payload
        if data.draw(st.booleans(), label="delete"):
            del target[key]
        else:
            target[key] = data.draw(_ODD, label="value")
    path = tmp_path / "fuzzed.pt"
    torch.save(_resealed(payload), path)
    try:
        actor, _, _ = load_checkpoint(path)
    except CheckpointError:
        return
    assert isinstance(actor, AttentionNetwork)
