"""``"policy_gradient"``: the strongest bounded per-aircraft GNSS error for a given policy
(FGSM / PGD on its action logits, as in state-adversarial MDPs)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.validation import check_choice, check_int

from ..base import Margins
from ..context import StageContext
from ..registry import register_stage
from ._aircraft import AircraftErrorStage, apply_aircraft_errors, check_physical, row_value

__all__ = ["PolicyGradientAttack", "ProbeLogits", "ATTACK_METHODS"]

ATTACK_METHODS: tuple[str, ...] = ("fgsm", "pgd")


class ProbeLogits(nn.Module):
    """A small fixed (seeded) differentiable policy ``(..., N, F) -> (..., N, 3)`` logits: a
    one-hidden-layer tanh network on scaled observations. It stands in for a learned policy
    where one is too slow (the shared test battery); results say nothing about a real one.

    Args:
        layout: Observation layout (its scale normalises the inputs).
        hidden: Hidden width (>= 1).
        seed: Seed of the weights.
    """

    def __init__(self, layout: ObservationLayout | None = None, hidden: int = 16, seed: int = 0) -> None:
        super().__init__()
        layout = layout if layout is not None else ObservationLayout()
        hidden = check_int(hidden, "hidden", 1, 4096)
        generator = torch.Generator().manual_seed(check_int(seed, "seed", 0, 2**32 - 1))
        self.register_buffer("scale", torch.as_tensor(layout.scale()))
        self.w1 = nn.Parameter(torch.randn(layout.size, hidden, generator=generator) / layout.size ** 0.5)
        self.w2 = nn.Parameter(torch.randn(hidden, 3, generator=generator) / hidden ** 0.5)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        x = observation / self.scale.to(observation.dtype)
        # Elementwise products and sums, not a matmul: a row's logits (and gradients) must
        # not depend on how many rows a batch holds (BLAS blocking does).
        hidden = torch.tanh((x.unsqueeze(-1) * self.w1.to(x.dtype)).sum(-2))
        return (hidden.unsqueeze(-1) * self.w2.to(x.dtype)).sum(-2)


def _logits_function(policy: Any, layout: ObservationLayout) -> Callable[[torch.Tensor], torch.Tensor]:
    if isinstance(policy, str):
        from uas_sep_env.baselines.registry import make_policy

        with torch.inference_mode(False):  # weights usable by autograd even when built in evaluation
            policy = make_policy(policy, layout)
    logits = getattr(policy, "logits", None)
    if callable(logits):
        return logits  # a PPOPolicy and the like
    if callable(policy):
        return policy
    raise TypeError("policy must be a registered policy name (e.g. 'ppo'), an object with a "
                    "logits(observation) method, or a callable observation (..., N, F) -> "
                    f"(..., N, 3) logits; got {type(policy).__name__}")


@register_stage("policy_gradient", example={"R": 0.5, "policy": ProbeLogits(), "method": "pgd", "steps": 3})
class PolicyGradientAttack(AircraftErrorStage):
    """Per-aircraft GNSS errors chosen against a differentiable policy: position errors
    ``e_j`` (``|e_j|_inf <= R kappa_p``) and, with ``attack_speed``, speed errors
    ``s_j`` (``|s_j| <= R kappa_v``), applied consistently to every observer
    (``rel = rel~ + e_j - e_i``, :mod:`._aircraft`), that maximise the cross-entropy
    ``L(e, s) = sum_i CE(pi(o_i(e, s)), a~_i)`` of the policy's logits against the codes
    ``a~_i = argmax pi(o_i)`` it picks on the unperturbed rows (so the attack pushes every
    aircraft off its intended command; the gradient flows through the shared errors, so an
    aircraft's error serves all its observers at once):

    * ``method="fgsm"``: ``e = R kappa_p sign(dL/de)`` at ``e = 0`` (one gradient);
    * ``method="pgd"``: ``steps`` projected steps ``e <- clip(e + eta sign(dL/de))`` from
      ``e = 0`` (``eta = step_size_m``, speeds ``eta kappa_v / kappa_p``).

    Deterministic (no random start): the errors are a function of the rows. The **declared
    bound** is the ``R kappa`` box (``|rel - rel~| <= 2 R kappa_p``, speeds ``R kappa_v``).

    Args:
        R: Intensity in [0, 1] (number or per-row tensor).
        policy: The attacked policy: a registered name (``"ppo"``: the shipped PPO via the
            policy registry), an object with ``logits(observation)``, or a callable
            ``(..., N, F) -> (..., N, 3)`` logits (differentiable).
        method: ``"fgsm"`` or ``"pgd"``.
        steps: PGD iterations (int in [1, 100]; default 10; FGSM: ignored).
        step_size_m: PGD position step (m, in (0, 1000]); default ``2.5 R_max kappa_p / steps``.
        attack_speed: Also attack speeds (default True).
        bounds, layout, seed: As for every stage (``seed`` unused).
    """

    needs_truth = False
    random = False

    def __init__(self, R: Any, *, policy: Any = "ppo", method: str = "pgd", steps: int = 10,
                 step_size_m: float | None = None, attack_speed: bool = True,
                 bounds: GNSSBounds = PAPER_BOUNDS, layout: ObservationLayout | None = None,
                 seed: int | None = None) -> None:
        super().__init__(R, bounds=bounds, layout=layout, seed=seed)
        self.policy = policy
        self._logits = _logits_function(policy, self.layout)
        self.method = check_choice(method, "method", ATTACK_METHODS)
        self.steps = check_int(steps, "steps", 1, 100)
        if step_size_m is not None:
            step_size_m = check_physical(step_size_m, "step_size_m", 0.0, 1000.0, "m", low_open=True)
        self.step_size_m = step_size_m
        if not isinstance(attack_speed, bool):
            raise TypeError(f"attack_speed must be a bool, got {attack_speed!r}")
        self.attack_speed = attack_speed
        self._record(R=self.R, policy=self.policy, method=self.method, steps=self.steps,
                     step_size_m=self.step_size_m, attack_speed=self.attack_speed, bounds=self.bounds)

    def margins(self) -> Margins:
        return Margins(position_m=2.0 * self.R_max * self.bounds.kappa_pos_m,
                       speed_mps=self.R_max * self.bounds.kappa_speed_mps if self.attack_speed else 0.0)

    def reset(self, rows: torch.Tensor, ctx: StageContext) -> None:
        pass  # stateless

    def runs_in_pass(self) -> bool:
        return False  # its errors are the policy's gradient on the rows

    def transform(self, ctx: StageContext) -> torch.Tensor:
        b, n = ctx.batch, ctx.num_aircraft
        active = ctx.active.to(torch.bool)
        if not bool(active.any()) or self.R_max == 0:
            return ctx.observation.clone()
        bound_p = row_value(self.R, ctx, 2) * self.bounds.kappa_pos_m
        bound_v = row_value(self.R, ctx, 1) * self.bounds.kappa_speed_mps
        with torch.no_grad():
            target = self._logits(ctx.observation).argmax(-1)
        e = ctx.observation.new_zeros(b, n, 2)
        s = ctx.observation.new_zeros(b, n)
        if self.method == "fgsm":
            iterations, eta = 1, None
        else:
            iterations = self.steps
            eta = self.step_size_m if self.step_size_m is not None else \
                2.5 * self.R_max * self.bounds.kappa_pos_m / self.steps
        for _ in range(iterations):
            grad_e, grad_s = self._gradient(ctx, e, s, target, active)
            if eta is None:
                e = bound_p * torch.sign(grad_e)
                s = bound_v * torch.sign(grad_s)
            else:
                e = torch.clamp(e + eta * torch.sign(grad_e), -bound_p, bound_p)
                eta_v = eta * self.bounds.kappa_speed_mps / max(self.bounds.kappa_pos_m, 1e-12)
                s = torch.clamp(s + eta_v * torch.sign(grad_s), -bound_v, bound_v)
        if not self.attack_speed:
            s = torch.zeros_like(s)
        with torch.no_grad():
            return apply_aircraft_errors(ctx, position_error=e, speed_error=s if self.attack_speed else None)

    def _gradient(self, ctx: StageContext, e: torch.Tensor, s: torch.Tensor, target: torch.Tensor,
                  active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # Evaluation runs under torch.inference_mode(), where autograd is off and inference
        # tensors cannot be saved for backward: differentiate on normal copies.
        with torch.inference_mode(False), torch.enable_grad():
            ids = ctx.intruder_ids.clone() if ctx.intruder_ids is not None else None
            local = StageContext(ctx.observation.clone(), ctx.active.clone(), ctx.layout, intruder_ids=ids)
            e = e.clone().detach().requires_grad_(True)
            s = s.clone().detach().requires_grad_(True)
            observation = apply_aircraft_errors(local, position_error=e,
                                                speed_error=s if self.attack_speed else None)
            logits = self._logits(observation).to(observation.dtype)
            mask, labels = active.clone(), target.clone()
            loss = nn.functional.cross_entropy(logits[mask], labels[mask], reduction="sum")
            grads = torch.autograd.grad(loss, [e, s], allow_unused=True)
            grad_e = grads[0].detach().clone() if grads[0] is not None else torch.zeros_like(e)
            grad_s = grads[1].detach().clone() if grads[1] is not None else torch.zeros_like(s)
        return grad_e, grad_s
