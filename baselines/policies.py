"""Policy objects with one interface, and the non-learned baselines.

Every policy maps observation rows (physical units, the layout of
:class:`~uas_sep_env.layout.ObservationLayout`) to action codes {0, 1, 2} = decelerate,
hold, accelerate, and can be called three ways:

* ``policy(obs)`` with a Gymnasium observation ``{"observation": (N, F), "active": (N,)}``
  or a bare ``(..., N, F)`` NumPy array -> NumPy ``int64`` codes ``(..., N)``;
* ``policy(td)`` with a TensorDict holding ``("agents", "observation")`` (and optionally
  ``("agents", "active")``) -> the same TensorDict with ``("agents", "action")`` written;
* ``policy.as_module()`` -> a ``TensorDictModule`` for TorchRL collectors and ``env.rollout``.

Baselines: :class:`HoldSpeed` (no control), :class:`RandomPolicy` (its own seeded
generator) and :class:`RuleBasedPolicy` (closest-point-of-approach prediction with a
right-of-way rule, what a controller would write).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn

from uas_sep_env.constants import CRUISE_SPEED_MPS, NMAC_DISTANCE_M, SPEED_STEP_MPS
from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.validation import check_nonnegative, check_positive

__all__ = [
    "Policy",
    "HoldSpeed",
    "RandomPolicy",
    "RuleBasedConfig",
    "RuleBasedPolicy",
    "DECELERATE",
    "HOLD",
    "ACCELERATE",
]

DECELERATE, HOLD, ACCELERATE = 0, 1, 2



class Policy:
    """Base class: subclasses implement :meth:`act`; calling conventions live here.

    Args:
        layout: Observation layout of the env the policy flies in (needed by policies that
            read features; ``None`` for layout-free ones such as :class:`HoldSpeed`).
    """

    name = "policy"

    def __init__(self, layout: ObservationLayout | None = None) -> None:
        if layout is not None and not isinstance(layout, ObservationLayout):
            raise TypeError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
        self.layout = layout

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """Action codes for every slot.

        Args:
            observation: ``(..., N, F)`` float rows in physical units.
            active: ``(..., N)`` bool; codes of inactive slots are ignored by the env.

        Returns:
            ``(..., N)`` int64 codes in {0, 1, 2}.
        """
        raise NotImplementedError

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - optional hook
        """Start of an evaluation run; stochastic policies reseed their own generator."""

    # ------------------------------------------------------------------ calling conventions
    def _check_rows(self, observation: torch.Tensor) -> None:
        if observation.ndim < 2:
            raise ValueError(
                f"observation must have shape (..., N, F), got {tuple(observation.shape)}"
            )
        if self.layout is not None and observation.shape[-1] != self.layout.size:
            raise ValueError(
                f"observation rows must have {self.layout.size} features (layout), "
                f"got shape {tuple(observation.shape)}"
            )

    def __call__(self, obs: Any) -> Any:
        """Gymnasium dict / NumPy array -> NumPy codes; TensorDict -> TensorDict with actions."""
        if isinstance(obs, TensorDictBase):
            observation = obs.get(OBSERVATION_KEY)
            active = obs.get(ACTIVE_KEY, None)
            active = (
                torch.ones(observation.shape[:-1], dtype=torch.bool, device=observation.device)
                if active is None
                else active.reshape(observation.shape[:-1]).bool()
            )
            self._check_rows(observation)
            with torch.no_grad():
                obs.set(ACTION_KEY, self.act(observation, active))
            return obs
        if isinstance(obs, Mapping):
            if "observation" not in obs:
                raise KeyError("a dict observation must hold an 'observation' entry (N, F)")
            array = np.asarray(obs["observation"], dtype=np.float32)
            active_np = obs.get("active")
            active_np = (
                np.ones(array.shape[:-1], dtype=bool)
                if active_np is None
                else np.asarray(active_np).astype(bool)
            )
        elif isinstance(obs, np.ndarray | torch.Tensor):
            array = obs.detach().cpu().numpy() if isinstance(obs, torch.Tensor) else obs
            array = np.asarray(array, dtype=np.float32)
            active_np = np.ones(array.shape[:-1], dtype=bool)
        else:
            raise TypeError(
                "policy input must be a Gymnasium dict observation, an array of shape "
                f"(..., N, F) or a TensorDict, got {type(obs).__name__}"
            )
        observation = torch.from_numpy(np.ascontiguousarray(array))
        self._check_rows(observation)
        if active_np.shape != tuple(observation.shape[:-1]):
            raise ValueError(
                f"active must have shape {tuple(observation.shape[:-1])}, got {active_np.shape}"
            )
        with torch.no_grad():
            codes = self.act(observation, torch.from_numpy(active_np))
        return codes.cpu().numpy().astype(np.int64)

    def as_module(self) -> TensorDictModule:
        """A ``TensorDictModule`` reading ``("agents", "observation")`` and ``("agents",
        "active")`` and writing ``("agents", "action")``."""
        return TensorDictModule(
            _ActModule(self), in_keys=[OBSERVATION_KEY, ACTIVE_KEY], out_keys=[ACTION_KEY]
        )


class _ActModule(nn.Module):
    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.policy = policy
        # Expose trainable parameters (if any) so `.to()`/`.parameters()` behave.
        if isinstance(getattr(policy, "network", None), nn.Module):
            self.network = policy.network

    def forward(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.policy.act(observation, active.reshape(observation.shape[:-1]).bool())


class HoldSpeed(Policy):
    """No control: every aircraft holds its speed (cruise). Shows how hard the traffic is."""

    name = "hold"

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        return torch.full(
            observation.shape[:-1], HOLD, dtype=torch.int64, device=observation.device
        )


class RandomPolicy(Policy):
    """Uniformly random codes from the policy's own generator (never a global RNG).

    Args:
        seed: Seed of the generator; :meth:`reset` with a seed reseeds it.
        probabilities: Probabilities of (decelerate, hold, accelerate), default uniform.
    """

    name = "random"

    def __init__(
        self, seed: int = 0, probabilities: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    ) -> None:
        super().__init__(None)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"seed must be an int, got {seed!r}")
        p = np.asarray(probabilities, dtype=np.float64)
        if p.shape != (3,) or (p < 0).any() or not np.isclose(p.sum(), 1.0):
            raise ValueError(
                f"probabilities must be 3 non-negative numbers summing to 1, got {probabilities!r}"
            )
        self._probabilities = torch.as_tensor(p, dtype=torch.float64)
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def reset(self, seed: int | None = None) -> None:
        self.generator.manual_seed(self.seed if seed is None else int(seed))

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        shape = observation.shape[:-1]
        n = int(np.prod(shape)) if len(shape) else 1
        codes = torch.multinomial(
            self._probabilities, n, replacement=True, generator=self.generator
        )
        return codes.reshape(shape).to(observation.device)


@dataclass(frozen=True)
class RuleBasedConfig:
    """Parameters of :class:`RuleBasedPolicy`.

    Defaults were picked on seeds 1000-1009 of the default scenario (disjoint from the
    benchmark seeds): a 175 m radius beat 150-300 m radii and 30-120 s look-aheads (larger
    radii trigger more manoeuvres, which create secondary conflicts).

    Args:
        protected_radius_m: Predicted miss distance below which a pair is in conflict.
        lookahead_s: Conflicts further ahead than this are ignored.
        speed_tolerance_mps: With no conflict, speeds within this of cruise are held.
    """

    protected_radius_m: float = 1.75 * NMAC_DISTANCE_M
    lookahead_s: float = 60.0
    speed_tolerance_mps: float = SPEED_STEP_MPS / 2

    def __post_init__(self) -> None:
        check_positive(self.protected_radius_m, "protected_radius_m")
        check_positive(self.lookahead_s, "lookahead_s")
        check_nonnegative(self.speed_tolerance_mps, "speed_tolerance_mps")


class RuleBasedPolicy(Policy):
    """Closest-point-of-approach (CPA) deconfliction with a right-of-way rule, vectorised.

    For every valid intruder slot the straight-line CPA is predicted from the relative
    position and velocity. A pair is in conflict when the predicted miss distance is below
    ``protected_radius_m`` within ``lookahead_s``. Right of way: the aircraft that reaches
    the conflict first (at CPA it is ahead along its own track: the earlier aircraft at a
    crossing) keeps going and speeds up; the one behind gives way and slows down. In-trail
    closures (merges, overtakes; the predicted miss vector is ~0) are given to the current
    leader; exactly symmetric crossings are broken by "the aircraft with the other on its
    right gives way". Without a conflict the aircraft returns to cruise speed. Only the
    most imminent conflict (smallest time to CPA) is acted on.

    Args:
        layout: Observation layout (feature positions are read from it).
        config: :class:`RuleBasedConfig`.
    """

    name = "rule_based"

    def __init__(self, layout: ObservationLayout, config: RuleBasedConfig | None = None) -> None:
        if layout is None:
            raise TypeError("RuleBasedPolicy needs the env's ObservationLayout")
        super().__init__(layout)
        self.config = config if config is not None else RuleBasedConfig()
        if not isinstance(self.config, RuleBasedConfig):
            raise TypeError(f"config must be a RuleBasedConfig, got {type(self.config).__name__}")

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        lay = self.layout
        assert lay is not None
        own, intr = lay.split(observation)
        speed = own[..., lay.own_index("speed")].unsqueeze(-1)  # (..., N, 1)
        heading = own[..., lay.own_index("heading")].unsqueeze(-1)
        valid = intr[..., lay.intruder_index("valid")] > 0.5  # (..., N, K)
        re, rn = (
            intr[..., lay.intruder_index("rel_east")],
            intr[..., lay.intruder_index("rel_north")],
        )
        vi, hi = intr[..., lay.intruder_index("speed")], intr[..., lay.intruder_index("heading")]
        # Relative velocity (intruder minus own) in the world frame.
        dve = vi * torch.cos(hi) - speed * torch.cos(heading)
        dvn = vi * torch.sin(hi) - speed * torch.sin(heading)
        rv2 = dve**2 + dvn**2
        t_cpa = (-(re * dve + rn * dvn) / rv2.clamp(min=1e-6)).clamp(min=0.0)
        miss_e, miss_n = re + dve * t_cpa, rn + dvn * t_cpa
        d_cpa = torch.sqrt(miss_e**2 + miss_n**2)
        cfg = self.config
        conflict = valid & (d_cpa < cfg.protected_radius_m) & (t_cpa < cfg.lookahead_s)
        # Intruder position relative to own at CPA, projected on own track: > 0 -> intruder
        # ahead -> own gives way. When that is ambiguous (in-trail closure: the miss vector
        # is ~0), the aircraft currently behind gives way; exactly symmetric crossings:
        # the aircraft with the intruder on its right (negative cross-track) gives way.
        c, s = torch.cos(heading), torch.sin(heading)
        ahead_at_cpa = c * miss_e + s * miss_n
        along_now, cross_now = c * re + s * rn, -s * re + c * rn
        tie_m = 0.1 * cfg.protected_radius_m
        fallback = torch.where(along_now.abs() < tie_m, cross_now < 0, along_now > 0)
        give_way = torch.where(ahead_at_cpa.abs() < tie_m, fallback, ahead_at_cpa > 0)
        urgency = torch.where(conflict, t_cpa, torch.full_like(t_cpa, float("inf")))
        first = urgency.argmin(-1, keepdim=True)
        any_conflict = conflict.any(-1)
        yield_first = torch.gather(give_way, -1, first).squeeze(-1)
        resolve = torch.where(yield_first, DECELERATE, ACCELERATE)
        v = speed.squeeze(-1)
        tol = cfg.speed_tolerance_mps
        recover = torch.where(
            v < CRUISE_SPEED_MPS - tol,
            ACCELERATE,
            torch.where(v > CRUISE_SPEED_MPS + tol, DECELERATE, HOLD),
        )
        return torch.where(any_conflict, resolve, recover).to(torch.int64)
