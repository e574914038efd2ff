"""Any stage as a TorchRL transform of :class:`~uas_sep_env.adapters.envs.torchrl_env.UASSepTorchEnv`.

``StageTransform(stage)`` acts on the ``("agents", ...)`` entries (keys in
:mod:`uas_sep_env.keys`):

* an observation stage rewrites ``("agents", "observation")`` on reset and step (for the
  rows a partial reset restarts, only those rows' stage state is touched) and widens the
  spec bounds truthfully; Remote ID quantities it publishes go to
  ``("agents", "info", "remote_id", name)`` ``(B, N, 1)``;
* an action stage filters ``("agents", "action")`` against the observation *it* received
  (what reached it from the transforms inside it, so its place in a
  :class:`~torchrl.envs.Compose` means the same as the Gymnasium wrapper's in a stack).
  Under ``("agents", "info", report_key)`` it writes, at observation time, ``slack``
  ``(B, N, 3)`` and its diagnostics ``(B, N, 1)`` (e.g. ``min_barrier``); at decision time,
  in ``("next", ...)`` of the step like the reward, ``nominal_action`` / ``filtered_action``
  ``(B, N)`` int64 and ``overridden`` / ``infeasible`` ``(B, N, 1)`` bool (reset writes
  hold / ``False``). The base env receives the filtered codes; the rollout keeps the
  policy's at the root.

Every stage parameter may be a number or a ``(B,)`` tensor. Random streams derive from the
env's per-episode keys, so ``env.set_seed(s)`` alone fixes every draw.

The stage transforms at the front of a :class:`~torchrl.envs.TransformedEnv`'s transforms,
directly on the env, hand their stages to its simulator at the chain's first reset (again
only after the chain changes: a transform inserted, appended, moved): the simulator's plan
runs them (:mod:`uas_sep_env.stages.plan`) and the env writes their outputs, the handed action
stages' assessments and decisions included (the simulator decides on the codes it receives,
as for stages given to it; the transforms then do nothing per step); a stage transform
behind any other transform runs its stage after the step, in torch.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Compose, Transform, TransformedEnv

from uas_sep_env.filters.pairs import check_finite_rows, layout_for
from uas_sep_env.keys import (
    ACTION_KEY,
    ACTIVE_KEY,
    AGENT_INFO,
    AGENTS,
    INTRUDER_IDS_KEY,
    OBSERVATION_KEY,
    report_key,
)
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import derive_key

from ._env_context import env_context
from ._units import check_no_rescaling_before, check_physical_bounds
from .base import ActionStage, Assessment, ObservationStage, Stage
from .context import StageContext
from .plan import hand_to

__all__ = ["StageTransform", "REMOTE_ID_GROUP", "rates"]

REMOTE_ID_GROUP = (*AGENT_INFO, "remote_id")
"""Where published Remote ID quantities live: ``("agents", "info", "remote_id", name)``."""

_DECISIONS = ("nominal_action", "filtered_action", "overridden", "infeasible")


def _widen(spec: Bounded, inner: ObservationLayout, outer: ObservationLayout) -> Bounded:
    """``spec`` with bounds widened from ``inner``'s to ``outer``'s margins."""
    base_high = torch.as_tensor(inner.bounds()[1], dtype=torch.float64)
    wide_high = torch.as_tensor(outer.bounds()[1], dtype=torch.float64)
    margin = (wide_high - base_high).to(spec.dtype).to(spec.device)
    low, high = spec.space.low, spec.space.high
    return Bounded(low - margin, high + margin, shape=spec.shape, dtype=spec.dtype, device=spec.device)


class StageTransform(Transform):
    """Apply ``stage`` inside a :class:`~torchrl.envs.TransformedEnv` (module docstring).

    Args:
        stage: Any :class:`~uas_sep_env.stages.Stage` (a fresh copy is used).
    """

    def __init__(self, stage: Stage) -> None:
        if not isinstance(stage, Stage):
            raise TypeError(f"stage must be a uas_sep_env.stages.Stage, got {type(stage).__name__}")
        if isinstance(stage, ActionStage):
            key = stage.report_key
            super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[report_key(key, "slack")],
                             in_keys_inv=[ACTION_KEY], out_keys_inv=[ACTION_KEY])
        elif isinstance(stage, ObservationStage):
            super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])
        else:
            raise TypeError(f"{type(stage).__name__} is neither an ObservationStage nor an ActionStage")
        self.stage = stage.fresh()
        self._input_layout: ObservationLayout | None = None
        self._fallback_calls = 0
        self._forget_chain()

    @property
    def plan(self) -> Any | None:
        """The simulator's :class:`~uas_sep_env.stages.plan.StagePlan` this transform's stage
        was handed to (found at the chain's first reset), or ``None`` (post hoc)."""
        return self.__dict__.get("_handed")

    def clone(self) -> StageTransform:
        """A copy for another env, with its own fresh stage (no shared per-row state)."""
        copy = super().clone()
        copy.stage = self.stage.fresh()
        copy._input_layout = None
        copy._forget_chain()
        return copy

    def _keep(self, **values: Any) -> None:
        """Set plain attributes without ``nn.Module.__setattr__`` (which checks parameters,
        buffers and submodules: microseconds on every step)."""
        self.__dict__.update(values)

    def _forget_chain(self) -> None:
        self._keep(_handed=None, _hand_checked=False, _untouched=None, _order_checked=False)

    def set_container(self, container: Any) -> None:
        super().set_container(container)
        self._forget_chain()

    def empty_cache(self) -> None:  # torchrl calls it when the chain changes (insert, append, to)
        super().empty_cache()
        self._forget_chain()

    def reset_parent(self) -> None:
        super().reset_parent()
        self._forget_chain()

    # ------------------------------------------------------------------ hand-over
    def _hand_over(self, tensordict: TensorDictBase | None) -> None:
        """Before the chain's first reset: hand the stages of the stage transforms at the front
        of the env's transforms to its simulator (module docstring)."""
        try:
            env = self.container
        except (AttributeError, ValueError):  # not in an env (yet), or inside a foreign container
            env = None
        base = getattr(env, "base_env", None) if isinstance(env, TransformedEnv) else None
        airspace = getattr(base, "airspace", None)
        if airspace is None or not hasattr(airspace, "hand_stages") or isinstance(base, TransformedEnv):
            self._keep(_hand_checked=True)
            return
        transforms = list(env.transform.transforms) if isinstance(env.transform, Compose) else [env.transform]
        front = []
        for transform in transforms:
            if not isinstance(transform, StageTransform):
                break
            front.append(transform)
        plan, changed = hand_to(airspace, [t.stage for t in front], owner=env, decides=True)
        if changed:
            reset = tensordict.get("_reset", None) if tensordict is not None else None
            if reset is not None and not bool(reset.all()):
                raise RuntimeError("the stage transforms changed: reset every row of the env first")
        for transform in transforms:
            if isinstance(transform, StageTransform):
                transform._keep(_handed=plan if transform in front else None, _hand_checked=True)

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        tensordict = super()._reset_env_preprocess(tensordict)
        if not self.__dict__.get("_order_checked", False):  # once per chain (forgotten with it)
            self._check_no_rescaling()
            self._keep(_order_checked=True)
        if not self.__dict__.get("_hand_checked", False):
            self._hand_over(tensordict)
        return tensordict

    # ------------------------------------------------------------------ plumbing
    def _airspace(self) -> Any | None:
        parent = self.parent
        base = getattr(parent, "base_env", None) if parent is not None else None
        airspace = getattr(base, "airspace", None)
        if airspace is None or not hasattr(airspace, "episode_keys") or len(base.batch_size) != 1:
            return None
        return airspace

    def _from_simulator(self) -> bool:
        """Whether the rows reaching this transform hold the simulator's intruder slots: only
        stage transforms (whose stages keep slot validity by contract) run before it. Else
        the stage reads the intruders from the rows' validity flags. Found once per chain."""
        if self._untouched is None:
            env, untouched = self.parent, True
            while isinstance(env, TransformedEnv) and untouched:
                inner = env.transform
                transforms = list(inner.transforms) if isinstance(inner, Compose) else [inner]
                untouched = all(isinstance(t, StageTransform) for t in transforms)
                env = env.base_env
            self._keep(_untouched=untouched)
        return bool(self._untouched)

    def _layout(self, size: int) -> ObservationLayout:
        """The input layout: the base env's (feature positions; bounds are widened in the
        spec, not here), else one inferred from the row length."""
        if self._input_layout is None or self._input_layout.size != size:
            parent = self.parent
            layout = getattr(getattr(parent, "base_env", None), "layout", None) if parent is not None else None
            ok = isinstance(layout, ObservationLayout) and layout.size == size
            self._input_layout = layout if ok else layout_for(size)
        return self._input_layout

    def _context(self, tensordict: TensorDictBase, rows: torch.Tensor | None,
                 attached: bool = True) -> StageContext:
        agents = tensordict.get(AGENTS)  # one group, then string keys (cheaper than nested keys)
        observation = agents.get(OBSERVATION_KEY[1])
        n, f = observation.shape[-2:]
        flat = observation if observation.ndim == 3 else observation.reshape(-1, n, f)
        active = agents.get(ACTIVE_KEY[1]).reshape(flat.shape[:-1])
        active = active if active.dtype == torch.bool else active.bool()
        info = agents.get(AGENT_INFO[1], None)
        remote: dict[str, torch.Tensor] = {}
        group = None if info is None else info.get(REMOTE_ID_GROUP[2], None)
        if group is not None:
            remote = {k: group.get(k).reshape(flat.shape[:-1]) for k in group.keys()}
        layout = self._layout(f)
        self.stage.layout = layout
        airspace = self._airspace() if attached else None
        if airspace is not None and airspace.num_envs == flat.shape[0]:
            # Attached: the observation is a fresh tensor of this step (from the simulator or
            # an inner stage), which the stage may overwrite.
            return env_context(airspace, flat, active, layout, remote_id=remote, rows=rows, owned=True,
                               from_simulator=self._from_simulator())
        # Detached (stored data, a foreign batch): a stage-owned stream per flat row.
        ids = None if info is None else info.get(INTRUDER_IDS_KEY[2], None)
        ids = None if ids is None else ids.reshape(*flat.shape[:-1], -1)
        key = derive_key(self.stage.seed or 0, 0x7E5)
        keys = torch.arange(flat.shape[0], device=flat.device, dtype=torch.long) + key
        step = torch.full((flat.shape[0],), self._fallback_calls, dtype=torch.long, device=flat.device)
        self._fallback_calls += 1
        return StageContext(flat, active, layout, intruder_ids=ids, episode_key=keys, step=step,
                            remote_id=remote, rows=rows)

    def _write(self, tensordict: TensorDictBase, ctx: StageContext) -> TensorDictBase:
        """Run the stage on ``ctx`` and write its output."""
        observation = tensordict.get(OBSERVATION_KEY)
        if isinstance(self.stage, ObservationStage):
            out = self.stage.transform(ctx)
            if out.data_ptr() != observation.data_ptr() or out.shape != observation.shape:
                tensordict.set(OBSERVATION_KEY, out.reshape(observation.shape))
            for name, value in self.stage.broadcast(ctx).items():
                tensordict.set((*REMOTE_ID_GROUP, name), value.reshape(*observation.shape[:-1], 1))
        else:
            self._write_assessment(tensordict, self.stage.assess(ctx), observation.shape)
        return tensordict

    def _write_assessment(self, tensordict: TensorDictBase, assessment: Assessment, shape: torch.Size) -> None:
        key = self.stage.report_key
        tensordict.set(report_key(key, "slack"), assessment.slack.reshape(*shape[:-1], 3))
        for name, value in assessment.extras.items():
            tensordict.set(report_key(key, name), value.reshape(*shape[:-1], 1))

    # ------------------------------------------------------------------ observation time
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.plan is None:
            return self._write(next_tensordict, self._context(next_tensordict, None))
        return next_tensordict  # handed: the simulator ran the stage and the env wrote its output

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        observation = tensordict_reset.get(OBSERVATION_KEY)
        if self.plan is not None:
            tensordict_reset = self._call(tensordict_reset)
        else:
            reset = tensordict.get("_reset", None) if tensordict is not None else None
            b = observation.reshape(-1, *observation.shape[-2:]).shape[0]
            rows = None if reset is None else reset.reshape(-1).to(observation.device)
            ctx = self._context(tensordict_reset, rows)
            self.stage.reset(torch.ones(b, dtype=torch.bool, device=observation.device) if rows is None
                             else rows, ctx)
            tensordict_reset = self._write(tensordict_reset, ctx)
        if isinstance(self.stage, ActionStage) and self.plan is None:  # (handed: the env reports)
            shape, device = observation.shape[:-1], observation.device
            hold = torch.ones(shape, dtype=torch.long, device=device)
            no = torch.zeros((*shape, 1), dtype=torch.bool, device=device)
            key = self.stage.report_key
            for field, value in zip(_DECISIONS, (hold, hold.clone(), no, no.clone()), strict=True):
                tensordict_reset.set(report_key(key, field), value)
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Apply to a tensordict outside an env (e.g. stored transitions; no truth there).
        The observation is validated (finite, validity flags 0/1) and never overwritten."""
        ctx = self._context(tensordict, None, attached=False)
        check_finite_rows(ctx.layout, ctx.observation, f"{OBSERVATION_KEY} given to {type(self).__name__}")
        return self._write(tensordict, ctx)

    # ------------------------------------------------------------------ decision time
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not isinstance(self.stage, ActionStage) or self.plan is not None:  # handed: the simulator decides
            return tensordict
        return self._filter_action(tensordict)

    def _filter_action(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.stage.report_key
        report = tensordict.get((*AGENT_INFO, key), None)
        slack = report.get("slack", None) if report is not None else None
        if slack is None:
            raise KeyError(f"{type(self).__name__}({type(self.stage).__name__}) needs "
                           f"{report_key(key, 'slack')} from its own reset or step output; step the "
                           "TransformedEnv with the tensordict it returned")
        nominal = tensordict.get(ACTION_KEY)
        nominal = nominal if nominal.dtype == torch.long else nominal.long()
        active = tensordict.get(ACTIVE_KEY).reshape(nominal.shape)
        active = active if active.dtype == torch.bool else active.bool()
        action, overridden, infeasible = self.stage.choose(Assessment(slack, {}), nominal, active)
        tensordict.set(ACTION_KEY, action)
        # One group, string keys: a nested key is resolved level by level on every set.
        report.set("nominal_action", nominal)
        report.set("filtered_action", action)
        report.set("overridden", overridden.unsqueeze(-1))
        report.set("infeasible", infeasible.unsqueeze(-1))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict = self._call(next_tensordict)
        if isinstance(self.stage, ActionStage) and self.plan is None:  # (handed: the env reported)
            group = (*AGENT_INFO, self.stage.report_key)
            decided, report = tensordict.get(group), next_tensordict.get(group)
            for field in _DECISIONS:
                report.set(field, decided.get(field))
        return next_tensordict

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs = observation_spec[OBSERVATION_KEY]
        self._check_units(obs)
        b_n, device = obs.shape[:-1], obs.device
        agents_info = observation_spec[AGENT_INFO] if AGENT_INFO in observation_spec.keys(True) \
            else None
        if agents_info is None:
            observation_spec[AGENT_INFO] = Composite(shape=b_n, device=device)
        if isinstance(self.stage, ObservationStage):
            inner = self._layout(obs.shape[-1])
            self.stage.layout = inner
            observation_spec[OBSERVATION_KEY] = _widen(obs, inner, self.stage.output_layout(inner))
            for name in self.stage.broadcast_fields:
                if REMOTE_ID_GROUP not in observation_spec.keys(True):
                    observation_spec[REMOTE_ID_GROUP] = Composite(shape=b_n, device=device)
                observation_spec[(*REMOTE_ID_GROUP, name)] = Unbounded(shape=(*b_n, 1), dtype=obs.dtype,
                                                                       device=device)
            return observation_spec
        key = self.stage.report_key
        observation_spec[(*AGENT_INFO, key)] = Composite(
            slack=Unbounded(shape=(*b_n, 3), dtype=obs.dtype, device=device),
            **{name: Unbounded(shape=(*b_n, 1), dtype=obs.dtype, device=device)
               for name in self.stage.extra_fields},
            nominal_action=Categorical(3, shape=b_n, dtype=torch.int64, device=device),
            filtered_action=Categorical(3, shape=b_n, dtype=torch.int64, device=device),
            overridden=Binary(n=1, shape=(*b_n, 1), dtype=torch.bool, device=device),
            infeasible=Binary(n=1, shape=(*b_n, 1), dtype=torch.bool, device=device),
            shape=b_n, device=device)
        return observation_spec


    def _check_no_rescaling(self) -> None:
        """Refuse a rescaling transform before this one (:mod:`uas_sep_env.stages._units`)."""
        parent = self.parent
        before = getattr(getattr(parent, "transform", None), "transforms", None) if parent is not None else None
        check_no_rescaling_before(before, OBSERVATION_KEY, type(self).__name__)

    def _check_units(self, obs: Any) -> None:
        """Refuse observations rescaled before this transform (at every spec computation)."""
        self._check_no_rescaling()
        if isinstance(obs, Bounded):
            check_physical_bounds(obs.space.low.detach().cpu().numpy(), obs.space.high.detach().cpu().numpy(),
                                  self._layout(obs.shape[-1]), type(self).__name__)


def rates(rollout: TensorDictBase, key: str = "cbf", batch_dims: int = 0) -> dict[str, torch.Tensor]:
    """Override and infeasibility rates of a rollout through an action stage whose reports
    live under ``("agents", "info", key)``.

    The denominator is the number of *active-aircraft decisions*: (aircraft, step) pairs with
    ``("agents", "active")`` set at the root of the step (the aircraft was flying when the
    action was applied). Rates are ``nan`` without any decision.

    Args:
        rollout: Tensordict with leading batch dims, e.g. ``(B, T)`` from ``env.rollout``.
        key: The action stage's ``report_key``.
        batch_dims: Leading dims to keep (0: one rate for everything; 1: one per env row).

    Returns:
        ``{"override_rate", "infeasibility_rate", "decisions"}`` of shape
        ``rollout.batch_size[:batch_dims]``.
    """
    active = rollout.get(ACTIVE_KEY).squeeze(-1)
    overridden = rollout.get(("next", *report_key(key, "overridden"))).squeeze(-1) & active
    infeasible = rollout.get(("next", *report_key(key, "infeasible"))).squeeze(-1) & active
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
