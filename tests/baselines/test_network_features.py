"""The attention network's input features are bit-for-bit those of the straightforward
per-pair formulation (the sweep's records depend on every bit: an argmax can flip)."""

from __future__ import annotations

import torch
from torchrl.envs.utils import step_mdp
from uas_sep_env.baselines.network import AttentionNetwork
from uas_sep_env.baselines.ppo import load_shipped_policy

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv


def _reference_features(net: AttentionNetwork, observation: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The per-pair formulation the network used before its per-row trig (kept as the oracle)."""
    own_raw, intr_raw = net.layout.split(observation)
    own_scale, _ = net.layout.split(net.scale)
    own = own_raw[..., net._own_cols] / own_scale[net._own_cols]
    j = net._j
    valid = intr_raw[..., j["valid"]] > 0.5
    owner, slot = valid.nonzero(as_tuple=True)
    intr = intr_raw[owner, slot]
    heading = own_raw[owner, net._i_heading]
    speed = own_raw[owner, net._i_speed]
    c, s = torch.cos(heading), torch.sin(heading)
    re, rn = intr[:, j["rel_east"]], intr[:, j["rel_north"]]
    along, cross = c * re + s * rn, -s * re + c * rn
    v_int, h_int = intr[:, j["speed"]], intr[:, j["heading"]]
    dh = h_int - heading
    rv_along = v_int * torch.cos(dh) - speed
    rv_cross = v_int * torch.sin(dh)
    dist = torch.sqrt(along**2 + cross**2 + 1e-6)
    closing = -(along * rv_along + cross * rv_cross)
    rv2 = rv_along**2 + rv_cross**2 + 1e-3
    t_cpa = (closing / rv2).clamp(0.0, 6.0 * net._time_scale)
    d_cpa = torch.sqrt((along + rv_along * t_cpa) ** 2 + (cross + rv_cross * t_cpa) ** 2 + 1e-6)
    p, v, t = net._pos_scale, net._speed_scale, net._time_scale
    derived = torch.stack([along / p, cross / p, rv_along / v, rv_cross / v, torch.cos(dh), torch.sin(dh),
                           dist / p, t_cpa / t, d_cpa / p, v_int / v], dim=-1)
    return own, torch.cat([own[owner], derived], dim=-1), owner, valid


def _dense_traffic_rows(steps: int = 400) -> torch.Tensor:
    env = UASSepTorchEnv(num_envs=3, seed=0)
    policy = load_shipped_policy(env.layout)
    td = env.reset()
    with torch.inference_mode():
        for _ in range(steps):
            td = step_mdp(env.step(policy(td)), keep_other=True)
    observation, active = td["agents", "observation"], td["agents", "active"].squeeze(-1)
    return observation[active].clone()


def test_features_are_bitwise_the_per_pair_formulation() -> None:
    net = load_shipped_policy().network
    rows = _dense_traffic_rows()
    with torch.inference_mode():
        fast, reference = net.features(rows), _reference_features(net, rows)
    assert reference[1].shape[0] > rows.shape[0]  # dense traffic: more pairs than aircraft
    for a, b in zip(fast, reference, strict=True):
        assert a.dtype == b.dtype and torch.equal(a, b)
