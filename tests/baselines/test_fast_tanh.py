"""The trainer's fast activation is tanh: values within float rounding, the exact gradient
formula, and it is off wherever a policy is evaluated or loaded."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from uas_sep_env.baselines.network import AttentionNetwork, Tanh, fast_tanh
from uas_sep_env.baselines.ppo import load_shipped_policy, make_networks

from uas_sep_env.layout import ObservationLayout


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-60.0, max_value=60.0, allow_nan=False, width=32))
def test_fast_tanh_is_tanh_within_rounding(x: float) -> None:
    value = torch.tensor([x], dtype=torch.float32)
    assert abs(float(fast_tanh(value)) - float(torch.tanh(value))) <= 3e-7
    assert -1.0 <= float(fast_tanh(value)) <= 1.0


def test_fast_tanh_gradient_is_one_minus_y_squared() -> None:
    x = torch.linspace(-8.0, 8.0, 4001, dtype=torch.float64, requires_grad=True)
    y = fast_tanh(x)
    (grad,) = torch.autograd.grad(y, x, torch.ones_like(y))
    torch.testing.assert_close(grad, 1.0 - torch.tanh(x.detach()) ** 2, rtol=0, atol=1e-12)
    assert torch.autograd.gradcheck(fast_tanh, (x[::400].detach().clone().requires_grad_(),))


def test_network_switches_every_activation_and_defaults_to_exact() -> None:
    torch.manual_seed(0)
    actor, _ = make_networks(ObservationLayout(), 16, 2)
    activations = [m for m in actor.modules() if isinstance(m, Tanh)]
    assert len(activations) == 3 and not any(m.fast for m in activations)
    layout = ObservationLayout()
    observation = torch.randn(64, layout.size) * 300.0
    for slot in range(layout.num_intruders):  # about half the slots hold an intruder
        observation[:, layout.intruder_column(slot, "valid")] = (torch.rand(64) < 0.5).float()
    exact = actor(observation)
    torch.testing.assert_close(exact, _plain_tanh_copy(actor)(observation), rtol=0, atol=0)
    assert actor.use_fast_tanh() is actor and all(m.fast for m in activations)
    torch.testing.assert_close(actor(observation), exact, rtol=0, atol=1e-5)
    actor.use_fast_tanh(False)
    torch.testing.assert_close(actor(observation), exact, rtol=0, atol=0)


def _plain_tanh_copy(net: AttentionNetwork) -> AttentionNetwork:
    """The same weights with ``torch.nn.Tanh`` (what the network held before ``Tanh``)."""
    copy = AttentionNetwork(net.layout, net.out_features, net.embed_dim, net.num_heads)
    copy.load_state_dict(net.state_dict())
    for seq in (copy.own_encoder, copy.intruder_encoder, copy.head):
        for i, module in enumerate(seq):
            if isinstance(module, Tanh):
                seq[i] = torch.nn.Tanh()
    return copy


def test_loaded_policies_run_the_exact_activation() -> None:
    policy = load_shipped_policy()
    assert not any(m.fast for m in policy.network.modules() if isinstance(m, Tanh))
