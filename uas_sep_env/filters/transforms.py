"""TorchRL transforms: GNSS degradation and the two runtime safety filters.

Thin adapters over :mod:`uas_sep_env.filters` acting on the ``("agents", ...)`` entries of
:class:`~uas_sep_env.envs.torchrl_env.UASSepTorchEnv` (or any env with the same keys)::

    >>> from torchrl.envs import Compose, TransformedEnv
    >>> from uas_sep_env import UASSepTorchEnv
    >>> from uas_sep_env.filters import CBFActionFilterTransform, GNSSDegradationTransform
    >>> env = TransformedEnv(UASSepTorchEnv(num_envs=2, seed=0), Compose(
    ...     GNSSDegradationTransform(R=0.5, seed=0), CBFActionFilterTransform(R_max=0.5)))
    >>> td = env.rollout(3)
    >>> td["next", "agents", "cbf_overridden"].shape
    torch.Size([2, 3, 65, 1])

* :class:`GNSSDegradationTransform` degrades ``("agents", "observation")`` on reset and step
  and widens its spec bounds truthfully. It owns a ``torch.Generator`` (seed at
  construction or with :meth:`GNSSDegradationTransform.set_seed`), independent of the env's.
* :class:`ObservationFilterTransform` replaces ``("agents", "observation")`` by ``o*``.
* :class:`CBFActionFilterTransform` filters ``("agents", "action")`` against the
  observation *it* returned (what reached it from the inner transforms), so its place in a
  :class:`~torchrl.envs.Compose` means the same as the Gymnasium wrapper's in a stack.
  Keys it adds (all under ``"agents"``):

  - observation-time (computed from the observation at time ``t``, at the root of step
    ``t``): ``cbf_slack`` ``(B, N, 3)`` worst DT-CBF slack per action code and
    ``cbf_min_barrier`` ``(B, N, 1)`` lowest worst-case barrier (m^2, ``inf`` with no
    intruder in view);
  - decision-time (for the action applied at ``t``, in ``("next", "agents", ...)`` of step
    ``t``, like the reward): ``nominal_action`` and ``filtered_action`` ``(B, N)`` int64,
    ``cbf_overridden`` and ``cbf_infeasible`` ``(B, N, 1)`` bool. TorchRL carries them to
    the root of step ``t + 1`` (where they describe the previous decision); reset writes
    hold / ``False``.

  The base env receives the filtered codes in ``("agents", "action")`` and the policy's in
  ``("agents", "nominal_action")``; the rollout keeps the policy's action at the root.
  :func:`cbf_rates` computes the override and infeasibility rates of a rollout.

Every rate and weight may be a number or a ``(B,)`` tensor (one value per batch row).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from uas_sep_env.keys import (
    ACTION_KEY,
    ACTIVE_KEY,
    CBF_INFEASIBLE_KEY,
    CBF_MIN_BARRIER_KEY,
    CBF_OVERRIDDEN_KEY,
    CBF_SLACK_KEY,
    FILTERED_ACTION_KEY,
    NOMINAL_ACTION_KEY,
    OBSERVATION_KEY,
)
from uas_sep_env.layout import ObservationLayout

from .cbf import select_action
from .pairs import layout_for
from .params import Parameter
from .safety_filter import CBFSafetyFilter, GNSSDegrader, WorstCaseObservationFilter

__all__ = ["GNSSDegradationTransform", "ObservationFilterTransform",
           "CBFActionFilterTransform", "cbf_rates", "OBSERVATION_KEY", "ACTIVE_KEY",
           "ACTION_KEY"]

_DECISION_KEYS = (NOMINAL_ACTION_KEY, FILTERED_ACTION_KEY, CBF_OVERRIDDEN_KEY,
                  CBF_INFEASIBLE_KEY)


def _active(tensordict: TensorDictBase, observation: torch.Tensor) -> torch.Tensor | None:
    active = tensordict.get(ACTIVE_KEY, None)
    return None if active is None else active.reshape(observation.shape[:-1])


def _widen(spec: Bounded, margins: tuple[float, float]) -> Bounded:
    """``spec`` with bounds widened exactly as :meth:`ObservationLayout.with_margins` does."""
    layout = layout_for(spec.shape[-1])
    base_high = torch.as_tensor(layout.bounds()[1], dtype=torch.float64)
    wide_high = torch.as_tensor(layout.with_margins(*margins).bounds()[1], dtype=torch.float64)
    margin = (wide_high - base_high).to(spec.dtype).to(spec.device)
    low, high = spec.space.low, spec.space.high
    return Bounded(low - margin, high + margin, shape=spec.shape, dtype=spec.dtype,
                   device=spec.device)


class _ObservationTransform(Transform):
    """Rewrites ``("agents", "observation")`` on reset and step."""

    def __init__(self, layout: ObservationLayout | None) -> None:
        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])
        self._layout = layout

    def _margins(self) -> tuple[float, float]:
        raise NotImplementedError

    def _rewrite(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(OBSERVATION_KEY)
        tensordict.set(OBSERVATION_KEY, self._rows_with_active(observation, tensordict))
        return tensordict

    def _rows_with_active(self, observation: torch.Tensor,
                          tensordict: TensorDictBase) -> torch.Tensor:
        raise NotImplementedError

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._rewrite(next_tensordict)

    def _reset(self, tensordict: TensorDictBase,
               tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._rewrite(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Apply to a tensordict outside an env (e.g. stored transitions)."""
        return self._rewrite(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[OBSERVATION_KEY] = _widen(observation_spec[OBSERVATION_KEY],
                                                   self._margins())
        return observation_spec

    def layout_for(self, observation: torch.Tensor) -> ObservationLayout:
        """The given layout, or one inferred from the row length."""
        if self._layout is None or self._layout.size != observation.shape[-1]:
            self._layout = layout_for(observation.shape[-1])
        return self._layout


class GNSSDegradationTransform(_ObservationTransform):
    """Degrade ``("agents", "observation")``: ``o = (1 - R) s + R xi`` (the math of
    :class:`uas_sep_env.wrappers.GNSSDegradation`, which see for the models).

    Args:
        R: Degradation intensity in [0, 1], a number or a ``(B,)`` tensor.
        kappa_pos_m, kappa_speed_mps, model, adversary, alpha_s: as for the wrapper.
        seed: Seed of the transform's own generator (random models); ``None`` takes OS
            entropy at the first draw. Reseed with :meth:`set_seed`.
        layout: Observation layout (inferred from the row length when omitted).
    """

    def __init__(self, R: Parameter, kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                 model: str = "deterministic", adversary: str = "hide_danger",
                 alpha_s: Parameter = 5.0, seed: int | None = None,
                 layout: ObservationLayout | None = None) -> None:
        super().__init__(layout)
        self.degrader = GNSSDegrader(R, kappa_pos_m, kappa_speed_mps, model, adversary, alpha_s,
                                     layout=layout, seed=seed)

    def set_seed(self, seed: int | None) -> None:
        """Reseed the transform's own generator (same derivation as the Gymnasium wrapper's
        ``reset(seed=...)``, so equal seeds give equal draws)."""
        self.degrader.seed(seed)

    def _margins(self) -> tuple[float, float]:
        return self.degrader.margins()

    def _rows_with_active(self, observation: torch.Tensor,
                          tensordict: TensorDictBase) -> torch.Tensor:
        self.degrader.layout = self.layout_for(observation)
        return self.degrader.degrade(observation, _active(tensordict, observation))


class ObservationFilterTransform(_ObservationTransform):
    """Replace ``("agents", "observation")`` by the worst-case observation ``o*``.

    Args:
        R_max: Assumed degradation bound in [0, 1], number or ``(B,)`` tensor.
        alpha_s: Barrier weight in s (> 0), number or ``(B,)`` tensor.
        solver: ``"paper"`` or ``"exact"``.
        kappa_pos_m, kappa_speed_mps: Perturbation bounds.
        layout: Observation layout (inferred when omitted).
    """

    def __init__(self, R_max: Parameter, alpha_s: Parameter = 5.0, solver: str = "paper",
                 kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                 layout: ObservationLayout | None = None) -> None:
        super().__init__(layout)
        self.filter = WorstCaseObservationFilter(R_max, alpha_s, solver, kappa_pos_m,
                                                 kappa_speed_mps, layout=layout)

    def _margins(self) -> tuple[float, float]:
        return self.filter.margins()

    def _rows_with_active(self, observation: torch.Tensor,
                          tensordict: TensorDictBase) -> torch.Tensor:
        self.filter.layout = self.layout_for(observation)
        return self.filter.filter(observation, _active(tensordict, observation))


class CBFActionFilterTransform(Transform):
    """DT-CBF action filter on ``("agents", "action")`` (Algorithm 1, all intruders).

    See the module docstring for the keys it writes and when. Args as for
    :class:`uas_sep_env.wrappers.CBFActionFilter`; each rate or weight may be a ``(B,)``
    tensor.

    Args:
        R_max: Assumed degradation bound in [0, 1].
        alpha_s: Barrier weight in s (> 0).
        gamma: Barrier decay rate in (0, 1).
        solver: ``"paper"`` or ``"exact"``.
        kappa_pos_m, kappa_speed_mps: Perturbation bounds.
        layout: Observation layout (inferred when omitted).
    """

    def __init__(self, R_max: Parameter, alpha_s: Parameter = 5.0, gamma: Parameter = 0.2,
                 solver: str = "paper", kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                 layout: ObservationLayout | None = None) -> None:
        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[CBF_SLACK_KEY, CBF_MIN_BARRIER_KEY],
                         in_keys_inv=[ACTION_KEY], out_keys_inv=[ACTION_KEY])
        self.filter = CBFSafetyFilter(R_max, alpha_s, gamma, solver, kappa_pos_m,
                                      kappa_speed_mps, layout=layout)
        self._layout = layout

    # ------------------------------------------------------------ observation time
    def _observe(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(OBSERVATION_KEY)
        if self._layout is None or self._layout.size != observation.shape[-1]:
            self._layout = layout_for(observation.shape[-1])
            self.filter.layout = self._layout
        slack, min_barrier, _ = self.filter.assess(observation, _active(tensordict, observation))
        tensordict.set(CBF_SLACK_KEY, slack)
        tensordict.set(CBF_MIN_BARRIER_KEY, min_barrier.unsqueeze(-1))
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._observe(next_tensordict)

    def _reset(self, tensordict: TensorDictBase,
               tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset = self._observe(tensordict_reset)
        observation = tensordict_reset.get(OBSERVATION_KEY)
        shape, device = observation.shape[:-1], observation.device
        hold = torch.ones(shape, dtype=torch.long, device=device)
        no = torch.zeros((*shape, 1), dtype=torch.bool, device=device)
        for key, value in zip(_DECISION_KEYS, (hold, hold.clone(), no, no.clone()), strict=True):
            tensordict_reset.set(key, value)
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Observation-time keys for a tensordict outside an env."""
        return self._observe(tensordict)

    # ------------------------------------------------------------ decision time
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        slack = tensordict.get(CBF_SLACK_KEY, None)
        if slack is None:
            raise KeyError(f"{type(self).__name__} needs {CBF_SLACK_KEY} from its own reset or "
                           "step output; step the TransformedEnv with the tensordict it returned")
        nominal = tensordict.get(ACTION_KEY).long()
        active = tensordict.get(ACTIVE_KEY).reshape(nominal.shape)
        action, infeasible = select_action(slack, nominal, active)
        tensordict.set(ACTION_KEY, action)
        tensordict.set(NOMINAL_ACTION_KEY, nominal)
        tensordict.set(FILTERED_ACTION_KEY, action)
        tensordict.set(CBF_OVERRIDDEN_KEY, (active & (action != nominal)).unsqueeze(-1))
        tensordict.set(CBF_INFEASIBLE_KEY, infeasible.unsqueeze(-1))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict = self._observe(next_tensordict)
        for key in _DECISION_KEYS:
            next_tensordict.set(key, tensordict.get(key))
        return next_tensordict

    # ------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs = observation_spec[OBSERVATION_KEY]
        b_n = obs.shape[:-1]
        device = obs.device
        agents = observation_spec["agents"]
        agents["cbf_slack"] = Unbounded(shape=(*b_n, 3), dtype=obs.dtype, device=device)
        agents["cbf_min_barrier"] = Unbounded(shape=(*b_n, 1), dtype=obs.dtype, device=device)
        for name in ("nominal_action", "filtered_action"):
            agents[name] = Categorical(3, shape=b_n, dtype=torch.int64, device=device)
        for name in ("cbf_overridden", "cbf_infeasible"):
            agents[name] = Binary(n=1, shape=(*b_n, 1), dtype=torch.bool, device=device)
        return observation_spec


def cbf_rates(rollout: TensorDictBase, batch_dims: int = 0) -> dict[str, Any]:
    """Override and infeasibility rates of a rollout of an env with
    :class:`CBFActionFilterTransform`.

    The denominator is the number of *active-aircraft decisions*: (aircraft, step) pairs
    with ``("agents", "active")`` set at the root of the step (the aircraft was flying when
    the action was applied). Rates are ``nan`` without any decision.

    Args:
        rollout: Tensordict with leading batch dims, e.g. ``(B, T)`` from ``env.rollout``.
        batch_dims: Leading dims to keep (0: one rate for everything; 1: one per env row).

    Returns:
        ``{"override_rate", "infeasibility_rate", "decisions"}`` tensors of shape
        ``rollout.batch_size[:batch_dims]``.
    """
    active = rollout.get(ACTIVE_KEY).squeeze(-1)
    overridden = rollout.get(("next", *CBF_OVERRIDDEN_KEY)).squeeze(-1) & active
    infeasible = rollout.get(("next", *CBF_INFEASIBLE_KEY)).squeeze(-1) & active
    dims = tuple(range(batch_dims, active.ndim))
    decisions = active.sum(dims)
    denominator = decisions.to(torch.float64)
    nan = torch.full_like(denominator, float("nan"))
    has = decisions > 0
    return {
        "override_rate": torch.where(has, overridden.sum(dims) / denominator, nan),
        "infeasibility_rate": torch.where(has, infeasible.sum(dims) / denominator, nan),
        "decisions": decisions,
    }
