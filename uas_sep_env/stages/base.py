"""The stage abstraction: a threat model or a safety filter, defined once.

A **stage** is one class over batched observation rows ``(B, N, F)`` (torch, any device):

* an :class:`ObservationStage` maps the rows it receives to new rows -- a GNSS threat model
  (``role = "threat"``, may read the simulator's truth) or an observation filter
  (``role = "observation_filter"``, reads only what the policy reads);
* an :class:`ActionStage` assesses each of the three action codes against the rows the policy
  saw and replaces unsafe codes (``role = "action_filter"``).

Parameters may be numbers or per-row ``(B,)`` tensors; stages may keep per-row state, restarted
by :meth:`Stage.reset` for the rows an env resets; random numbers come from the counter-based
streams of :mod:`uas_sep_env.rng`, keyed by the env's per-episode keys, so a row's draws never
depend on batching. From one definition come, with no per-stage code, the Gymnasium wrapper
(:class:`uas_sep_env.stages.gym.StageWrapper`), the vector wrapper
(:class:`uas_sep_env.stages.vector.VectorStageWrapper`), the TorchRL transform
(:class:`uas_sep_env.stages.torchrl.StageTransform`) and the standalone call on bare
observations (``stage(observation)`` / ``stage.filter(observation, action)``).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch

from uas_sep_env.filters.cbf import decide_codes, select_action
from uas_sep_env.filters.pairs import as_rows, check_finite_rows
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import derive_key
from uas_sep_env.simulator.sensing_filter import SensingFilter
from uas_sep_env.simulator.sensing_threat import SensingThreat
from uas_sep_env.validation import check_action_codes

from .context import StageContext

__all__ = ["Margins", "Stage", "ObservationStage", "ActionStage", "Assessment", "ActionDecision",
           "ActionReport"]


class Margins(NamedTuple):
    """How far a stage's output may leave the true bounds: relative positions and distances
    by ``position_m``, speeds by ``speed_mps`` (see
    :meth:`~uas_sep_env.layout.ObservationLayout.with_margins`)."""

    position_m: float = 0.0
    speed_mps: float = 0.0


def _to_tensor(observation: Any) -> tuple[torch.Tensor, bool]:
    """(tensor, came_from_numpy) without copying where possible."""
    if isinstance(observation, torch.Tensor):
        return observation, False
    if isinstance(observation, list | tuple):
        observation = np.asarray(observation)
    if not isinstance(observation, np.ndarray):
        raise TypeError(f"observation must be a NumPy array or a torch tensor, "
                        f"got {type(observation).__name__}")
    if observation.dtype.kind not in "fiu":
        raise TypeError(f"observation must be real numbers, got dtype {observation.dtype}")
    tensor = torch.from_numpy(np.ascontiguousarray(observation))
    if not tensor.dtype.is_floating_point:
        tensor = tensor.to(torch.float32)
    return tensor, True


def _as_mask(value: Any, shape: tuple[int, ...], name: str, device: torch.device,
             dtype: torch.dtype | None = torch.bool) -> torch.Tensor | None:
    if value is None:
        return None
    tensor = value if isinstance(value, torch.Tensor) else torch.as_tensor(np.asarray(value))
    if tuple(tensor.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(tensor.shape)}")
    return tensor.to(device=device, dtype=dtype) if dtype is not None else tensor.to(device)


def _out(x: torch.Tensor, numpy: bool) -> Any:
    return x.cpu().numpy() if numpy else x


class Stage:
    """Base of every stage (module docstring). Subclasses set :attr:`name` (the registry
    name), :attr:`role`, validate their parameters in ``__init__`` and record them with
    :meth:`_record`.

    Attributes:
        layout: The observation layout the stage reads (default: the environment's; the
            adapters set it from the env they wrap).
    """

    name: ClassVar[str] = ""
    role: ClassVar[str] = ""
    needs_truth: ClassVar[bool] = False
    """The stage reads the simulator's true state (threat models only; then it cannot be
    called on bare observations)."""
    random: ClassVar[bool] = False
    """The stage draws random numbers (from the episode keys; standalone: from ``seed``)."""
    offers_pairs: ClassVar[bool] = False
    """The class's ``transform`` returns exactly the rows a fused kernel wrote, so the pairs
    that kernel left may pass to the next stage (:mod:`uas_sep_env.stages._chain`). Read
    from the class itself, never inherited: a subclass that changes ``transform`` does not
    vouch by accident."""

    def __init__(self, layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        if layout is not None and not isinstance(layout, ObservationLayout):
            raise TypeError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
        self.layout = layout if layout is not None else ObservationLayout()
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
                raise TypeError(f"seed must be an int or None, got {seed!r}")
            if seed < 0:
                raise ValueError(f"seed must be >= 0, got {seed}")
            seed = int(seed)
        self.seed = seed
        self._arguments: dict[str, Any] = {}
        self._calls = 0

    # ------------------------------------------------------------------ identity
    def _record(self, **arguments: Any) -> None:
        """Record the (validated) constructor arguments: :meth:`arguments`, :meth:`fresh`,
        ``repr`` and the Gymnasium spec use them."""
        self._arguments = dict(arguments)

    def arguments(self) -> dict[str, Any]:
        """The keyword arguments that rebuild this stage (``type(self)(**arguments())``)."""
        out = dict(self._arguments)
        if self.seed is not None:
            out["seed"] = self.seed
        return out

    def fresh(self) -> Stage:
        """A new instance with the same parameters and no state (each adapter owns one)."""
        stage = type(self)(**self.arguments())
        stage.layout = self.layout
        return stage

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.arguments().items())
        return f"{type(self).__name__}({args})"

    @property
    def stream_salt(self) -> int:
        """A stable integer separating this stage's random streams from other stages' (its
        name, and its ``seed`` when given)."""
        return zlib.crc32(self.name.encode()) ^ ((self.seed or 0) * 0x9E3779B1 & 0xFFFFFFFF)

    # ------------------------------------------------------------------ state and bounds
    def reset(self, rows: torch.Tensor, ctx: StageContext) -> None:  # noqa: B027 - optional hook
        """Restart the per-row state of the ``(B,)`` bool mask ``rows`` (after the env reset
        them; ``ctx`` holds their first observation). Stateless stages do nothing."""

    def sensing_filter(self, num_rows: int, dtype: torch.dtype) -> SensingFilter | None:
        """This safety filter as one the simulator's fused sensing pass applies right after it
        writes each owner's row (:mod:`uas_sep_env.simulator.sensing_filter`), for ``num_rows`` batch
        rows in ``dtype``; ``None`` (the default) where it has no such form. A stage that
        returns one must be stateless, publish nothing, read nothing but the rows, and define
        this method in the same class as its :meth:`ObservationStage.transform` /
        :meth:`ActionStage.assess`, whose output the sensing pass must reproduce bit for bit."""
        return None

    def margins(self) -> Margins:
        """How far this stage moves observations outside the inner bounds."""
        return Margins()

    def output_layout(self, layout: ObservationLayout) -> ObservationLayout:
        """The layout (bounds) of this stage's output given its input's."""
        m = self.margins()
        return layout.with_margins(m.position_m, m.speed_mps) if any(m) else layout

    # ------------------------------------------------------------------ standalone calls
    def _standalone_context(self, observation: Any, active: Any, intruder_ids: Any,
                            remote_id: Any) -> tuple[StageContext, tuple[int, ...], bool]:
        """A context for a call on bare observations (validated: shape, finite entries,
        exact validity flags), with random streams from the stage's ``seed`` and a call
        counter."""
        tensor, numpy = _to_tensor(observation)
        as_rows(tensor, self.layout)
        check_finite_rows(self.layout, tensor)
        batch_shape = tuple(tensor.shape[:-2])
        rows3 = tensor.reshape(-1, *tensor.shape[-2:])
        b = rows3.shape[0]
        mask = _as_mask(active, tuple(tensor.shape[:-1]), "active", tensor.device)
        ids = _as_mask(intruder_ids, (*tensor.shape[:-1], self.layout.num_intruders), "intruder_ids",
                       tensor.device, torch.long)
        key = derive_key(self.seed if self.seed is not None else 0, 0x5A1E)
        keys = torch.arange(b, dtype=torch.long, device=tensor.device) + key
        step = torch.full((b,), self._calls, dtype=torch.long, device=tensor.device)
        self._calls += 1
        remote = {k: torch.as_tensor(np.asarray(v) if not isinstance(v, torch.Tensor) else v,
                                     device=tensor.device).reshape(b, -1)
                  for k, v in (remote_id or {}).items()}
        flying = rows3[..., self.layout.own_index("speed")] != 0  # inactive rows are zeros
        ctx = StageContext(
            rows3, mask.reshape(b, -1) if mask is not None else flying, self.layout,
            intruder_ids=None if ids is None else ids.reshape(b, *ids.shape[-2:]),
            episode_key=keys, step=step, remote_id=remote)
        return ctx, batch_shape, numpy


class ObservationStage(Stage):
    """A stage that rewrites observation rows: a threat model or an observation filter.

    Subclasses implement :meth:`transform` (and :meth:`margins` if outputs can leave the
    inner bounds, :meth:`broadcast` to publish per-aircraft Remote ID quantities).
    Contract: slot validity, slot order, headings of empty slots and inactive rows (zeros)
    are kept.
    """

    broadcast_fields: ClassVar[tuple[str, ...]] = ()
    """Names of the Remote ID quantities (:data:`~uas_sep_env.stages.context.REMOTE_ID_FIELDS`)
    this stage publishes."""

    def transform(self, ctx: StageContext) -> torch.Tensor:
        """``(B, N, F)`` new rows from ``ctx.observation`` (never modified in place)."""
        raise NotImplementedError

    def sensing_threat(self, num_rows: int, dtype: torch.dtype) -> SensingThreat | None:
        """This stage as a threat the simulator's fused sensing pass applies while it writes
        the rows (:mod:`uas_sep_env.simulator.sensing_threat`), for ``num_rows`` batch rows in
        ``dtype``; ``None`` (the default) where it has no such form. A stage that returns one
        must be stateless, publish nothing, and define this method in the same class as its
        :meth:`transform`, whose rows the sensing pass must reproduce bit for bit."""
        return None

    def broadcast(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        """Per-aircraft ``(B, N)`` Remote ID quantities for the stages outside this one
        (called after :meth:`transform` with the same context)."""
        return {}

    def __call__(self, observation: Any, active: Any = None, *, intruder_ids: Any = None,
                 remote_id: Any = None) -> Any:
        """Apply to bare observation rows ``(..., N, F)`` (NumPy in, NumPy out; torch in,
        torch out). Threat models that need the simulator's truth raise here."""
        ctx, batch_shape, numpy = self._standalone_context(observation, active, intruder_ids, remote_id)
        if self._calls == 1:
            self.reset(torch.ones(ctx.batch, dtype=torch.bool, device=ctx.device), ctx)
        out = self.transform(ctx).reshape(*batch_shape, *ctx.observation.shape[-2:])
        return _out(out, numpy)

    def degrade(self, observation: Any, active: Any = None, **kwargs: Any) -> Any:
        """Same as calling the stage (the name threat models are used by)."""
        return self(observation, active, **kwargs)


@dataclass(frozen=True)
class Assessment:
    """The action-independent part of an action-filter decision, at observation time.

    Attributes:
        slack: ``(B, N, 3)`` worst slack per action code; the code is certified safe when
            its slack is >= 0 (``+inf`` where nothing constrains the aircraft).
        extras: Named ``(B, N)`` float diagnostics (e.g. ``min_barrier``).
    """

    slack: torch.Tensor
    extras: dict[str, torch.Tensor]


@dataclass(frozen=True)
class ActionDecision:
    """One decision per aircraft (torch tensors, ``(B, N)`` unless noted).

    Attributes:
        action: Filtered codes {0, 1, 2} (long).
        nominal_action: The policy's codes (long).
        overridden: bool, active aircraft whose code was changed.
        infeasible: bool, active aircraft for which no code was certified.
        slack: ``(B, N, 3)`` per-code slack.
        active: bool, the aircraft that were decisions (the rates' denominator).
        extras: The assessment's diagnostics.
    """

    action: torch.Tensor
    nominal_action: torch.Tensor
    overridden: torch.Tensor
    infeasible: torch.Tensor
    slack: torch.Tensor
    active: torch.Tensor
    extras: dict[str, torch.Tensor]


@dataclass(frozen=True)
class ActionReport:
    """What :meth:`ActionStage.filter` decided, per aircraft (arrays of the input kind).

    Attributes:
        nominal_action, action: ``(..., N)`` the policy's and the filtered codes.
        overridden, infeasible: ``(..., N)`` bool (active aircraft only).
        slack: ``(..., N, 3)`` per-code slack.
        active: ``(..., N)`` bool, the aircraft that were decisions.
        extras: Named ``(..., N)`` diagnostics (e.g. ``min_barrier`` for the CBF filter).
    """

    nominal_action: Any
    action: Any
    overridden: Any
    infeasible: Any
    slack: Any
    active: Any
    extras: dict[str, Any]

    @property
    def decisions(self) -> int:
        """Number of active-aircraft decisions in this report."""
        return int(self.active.sum())

    def __getattr__(self, name: str) -> Any:  # report.min_barrier etc.
        extras = self.__dict__.get("extras", {})
        if name in extras:
            return extras[name]
        raise AttributeError(name)


class ActionStage(Stage):
    """A stage that replaces unsafe speed commands (a runtime action filter).

    Subclasses implement :meth:`assess`; :meth:`select` applies the selection rule of
    :func:`uas_sep_env.filters.cbf.select_action` (the nominal code when certified, else the
    closest certified one; with none certified, :attr:`fallback`).
    """

    role: ClassVar[str] = "action_filter"
    report_key: ClassVar[str] = ""
    """Group of this filter's reports (``info[report_key]``, ``("agents", "info", report_key,
    ...)``)."""
    extra_fields: ClassVar[tuple[str, ...]] = ()
    """Names of the ``(B, N)`` diagnostics :meth:`assess` returns in ``extras``."""
    fallback: ClassVar[str] = "least_violating"
    """``"least_violating"`` (largest slack) or ``"nominal"`` when no code is certified."""

    @property
    def code_fallback(self) -> str:
        """The rule :meth:`select` applies where no code's slack is >= 0: :attr:`fallback`
        (a filter whose ``fallback`` names another filter maps it to a rule)."""
        return self.fallback

    def assess(self, ctx: StageContext) -> Assessment:
        """Per-code slack of every aircraft in ``ctx`` (inactive rows: ``+inf``)."""
        raise NotImplementedError

    def pass_assessment(self, slack: torch.Tensor, least: torch.Tensor, active: torch.Tensor) -> Assessment:
        """The :meth:`assess` result from what the simulator's sensing pass left for this
        stage's sensing form (``slack`` ``(B, N, 3)``, least barrier ``(B, N)``, for the
        ``(B, N)`` bool ``active`` aircraft); the CBF filter's form by default (its least
        barrier is ``min_barrier``)."""
        return Assessment(slack, {"min_barrier": least})

    def select(self, assessment: Assessment, nominal: torch.Tensor,
               active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(action, infeasible)`` from an assessment and the policy's codes."""
        return select_action(assessment.slack, nominal, active, self.code_fallback)

    def choose(self, assessment: Assessment, nominal: torch.Tensor,
               active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(action, overridden, infeasible)``: :meth:`select` and the override mask (an
        active aircraft's code changed); one fused pass unless a subclass overrides
        :meth:`select`."""
        if type(self).select is ActionStage.select:
            return decide_codes(assessment.slack, nominal, active, self.code_fallback)
        action, infeasible = self.select(assessment, nominal, active)
        return action, active & (action != nominal), infeasible

    def decide(self, ctx: StageContext, nominal: torch.Tensor,
               assessment: Assessment | None = None) -> ActionDecision:
        """The whole decision (``nominal``: ``(B, N)`` long codes)."""
        assessment = assessment if assessment is not None else self.assess(ctx)
        nominal = nominal.to(device=ctx.device, dtype=torch.long)
        action, overridden, infeasible = self.choose(assessment, nominal, ctx.active)
        return ActionDecision(action, nominal, overridden, infeasible, assessment.slack, ctx.active,
                              assessment.extras)

    def filter(self, observation: Any, nominal_action: Any, active: Any = None, *,
               intruder_ids: Any = None, remote_id: Any = None) -> tuple[Any, ActionReport]:
        """Filter the policy's codes against bare rows ``(..., N, F)`` (what the policy saw).

        Returns:
            ``(action, report)``: filtered int64 codes of the input kind and an
            :class:`ActionReport`.
        """
        ctx, batch_shape, numpy = self._standalone_context(observation, active, intruder_ids, remote_id)
        shape = (*batch_shape, ctx.num_aircraft)
        codes = check_action_codes(nominal_action, shape, "nominal_action")
        if not isinstance(codes, torch.Tensor):
            codes = torch.from_numpy(np.asarray(codes, dtype=np.int64))
        d = self.decide(ctx, codes.to(ctx.device).reshape(ctx.batch, -1))

        def back(x: torch.Tensor) -> Any:
            return _out(x.reshape(*shape, *x.shape[2:]), numpy)

        report = ActionReport(back(d.nominal_action), back(d.action), back(d.overridden),
                              back(d.infeasible), back(d.slack), back(d.active),
                              {k: back(v) for k, v in d.extras.items()})
        return report.action, report


def rate(count: float, decisions: float) -> float:
    """``count / decisions``, NaN without decisions."""
    return count / decisions if decisions else math.nan
