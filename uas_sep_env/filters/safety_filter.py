"""Standalone GNSS degradation and safety filter objects, usable with no environment.

Each object validates its parameters once and then maps observation rows ``(..., N, F)``
(NumPy arrays or torch tensors, any float dtype, CPU or CUDA) to results of the same kind:

* :class:`GNSSDegrader` -- ``degrade(observation) -> observation``;
* :class:`WorstCaseObservationFilter` -- ``filter(observation) -> o*`` (the observation
  filter: hand the policy the worst-case state);
* :class:`CBFSafetyFilter` -- ``filter(observation, nominal_action) -> (action, report)``
  (Algorithm 1; actions are the environment's codes 0, 1, 2 = decelerate, hold, accelerate).

Any library's agent can call them::

    >>> import numpy as np
    >>> from uas_sep_env.filters import CBFSafetyFilter
    >>> cbf = CBFSafetyFilter(R_max=0.5)
    >>> observation = np.zeros((3, cbf.layout.size), dtype=np.float32)  # 3 slots, none flying
    >>> action, report = cbf.filter(observation, np.ones(3, dtype=np.int64))
    >>> action.tolist(), report.overridden.tolist()
    ([1, 1, 1], [False, False, False])

The layout defaults to the environment's (8 intruder slots); pass ``layout`` for others.
The mask of flying aircraft is inferred from a non-zero own speed unless ``active`` is given
(rows of aircraft not flying must be zeros, as the environments guarantee).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.validation import check_action_codes, check_choice, check_nonnegative

from .cbf import CBFDecision, cbf_assessment, cbf_filter
from .degradation import ADVERSARIES, MODELS, degradation_margins, degrade_observation
from .pairs import as_rows
from .params import Parameter, check_parameter, parameter_max
from .worst_case import (
    SOLVERS,
    WorstCaseState,
    filter_margins,
    worst_case_observation,
    worst_case_state,
)

__all__ = ["GNSSDegrader", "WorstCaseObservationFilter", "CBFSafetyFilter", "CBFReport",
           "derive_seed"]

_SEED_TAG = 0x474E5353  # "GNSS": keeps the degradation stream apart from the env's


def derive_seed(seed: int) -> int:
    """The degradation generator's seed for a reset seed (decorrelated from the env's own
    use of the same seed)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be an int, got {seed!r}")
    state = np.random.SeedSequence([int(seed) % 2**63, _SEED_TAG]).generate_state(2, np.uint32)
    return int(state[0]) << 31 | int(state[1]) >> 1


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


def _active(active: Any, observation: torch.Tensor) -> torch.Tensor | None:
    if active is None:
        return None
    mask = torch.as_tensor(np.asarray(active) if not isinstance(active, torch.Tensor) else active)
    if tuple(mask.shape) != tuple(observation.shape[:-1]):
        raise ValueError(f"active must have shape {tuple(observation.shape[:-1])}, "
                         f"got {tuple(mask.shape)}")
    return mask.to(device=observation.device, dtype=torch.bool)


def _out(x: torch.Tensor, numpy: bool) -> Any:
    return x.cpu().numpy() if numpy else x


class _Base:
    def __init__(self, kappa_pos_m: float, kappa_speed_mps: float, alpha_s: Parameter,
                 layout: ObservationLayout | None) -> None:
        self.kappa_pos_m = check_nonnegative(kappa_pos_m, "kappa_pos_m")
        self.kappa_speed_mps = check_nonnegative(kappa_speed_mps, "kappa_speed_mps")
        self.alpha_s = check_parameter(alpha_s, "alpha_s", "positive")
        if layout is None:
            layout = ObservationLayout()
        if not isinstance(layout, ObservationLayout):
            raise TypeError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
        self.layout = layout

    def _rows(self, observation: Any) -> tuple[torch.Tensor, bool]:
        tensor, numpy = _to_tensor(observation)
        as_rows(tensor, self.layout)
        return tensor, numpy


class GNSSDegrader(_Base):
    """Degrade observation rows: ``o = (1 - R) s + R xi`` (see
    :mod:`uas_sep_env.filters.degradation` for the three models).

    Args:
        R: Degradation intensity in [0, 1]; a number or a per-batch-row tensor ``(B,)``.
        kappa_pos_m: Position bound ``kappa_p`` (m, >= 0), default 60.
        kappa_speed_mps: Speed bound ``kappa_v`` (m/s, >= 0), default 2.
        model: ``"deterministic"`` (adversarial), ``"probabilistic"`` (R-contamination) or
            ``"uniform"`` (benign).
        adversary: ``"hide_danger"`` (paper) or ``"show_danger"``.
        alpha_s: Barrier weight (s) ranking intruders by criticality for the adversary.
        layout: Observation layout (default: the environment's).
        seed: Seed of the instance's own generator (random models only); ``None`` draws
            fresh OS entropy on first use.
    """

    def __init__(self, R: Parameter, kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                 model: str = "deterministic", adversary: str = "hide_danger",
                 alpha_s: Parameter = 5.0, layout: ObservationLayout | None = None,
                 seed: int | None = None) -> None:
        super().__init__(kappa_pos_m, kappa_speed_mps, alpha_s, layout)
        self.R = check_parameter(R, "R", "unit")
        self.model = check_choice(model, "model", MODELS)
        self.adversary = check_choice(adversary, "adversary", ADVERSARIES)
        self._generator: torch.Generator | None = None
        self._seed: int | None = None
        if seed is not None:
            self.seed(seed)

    def seed(self, seed: int | None) -> None:
        """(Re)seed the instance's generator from ``seed`` via :func:`derive_seed`;
        ``None`` draws fresh OS entropy."""
        self._seed = derive_seed(seed) if seed is not None else int(
            np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
        self._generator = None  # rebuilt on the observation's device at the next draw

    @property
    def seeded(self) -> bool:
        """Whether the generator has a seed yet (else the first draw takes OS entropy)."""
        return self._seed is not None

    def generator(self, device: torch.device) -> torch.Generator:
        """The instance's generator on ``device`` (created and seeded on first use)."""
        if self._seed is None:
            self.seed(None)
        if self._generator is None or self._generator.device != device:
            self._generator = torch.Generator(device=device)
            self._generator.manual_seed(self._seed)
        return self._generator

    def margins(self) -> tuple[float, float]:
        """``(position_margin_m, speed_margin_mps)`` by which degraded data can leave the
        true bounds (for :meth:`ObservationLayout.with_margins`)."""
        return degradation_margins(parameter_max(self.R), self.kappa_pos_m,
                                   self.kappa_speed_mps, self.model)

    def degrade(self, observation: Any, active: Any = None) -> Any:
        """Degraded rows of the same shape and kind (NumPy in, NumPy out)."""
        tensor, numpy = self._rows(observation)
        generator = self.generator(tensor.device) if self.model != "deterministic" else None
        out = degrade_observation(self.layout, tensor, self.R, self.kappa_pos_m,
                                  self.kappa_speed_mps, self.model, self.adversary, self.alpha_s,
                                  generator, _active(active, tensor))
        return _out(out, numpy)


class WorstCaseObservationFilter(_Base):
    """The observation filter: replace positions and speeds by the worst-case state's,
    ``o* = argmin_{U(o, R_max)} h`` (see :mod:`uas_sep_env.filters.worst_case`).

    Args:
        R_max: Assumed degradation bound in [0, 1]; number or per-row tensor.
        alpha_s: Barrier weight in s (> 0).
        solver: ``"paper"`` (closed form) or ``"exact"`` (true minimiser).
        kappa_pos_m, kappa_speed_mps, layout: as for :class:`GNSSDegrader`.
    """

    def __init__(self, R_max: Parameter, alpha_s: Parameter = 5.0, solver: str = "paper",
                 kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                 layout: ObservationLayout | None = None) -> None:
        super().__init__(kappa_pos_m, kappa_speed_mps, alpha_s, layout)
        self.R_max = check_parameter(R_max, "R_max", "unit")
        self.solver = check_choice(solver, "solver", SOLVERS)

    def margins(self) -> tuple[float, float]:
        """Bound widening that keeps ``o*`` inside declared bounds."""
        return filter_margins(parameter_max(self.R_max), self.kappa_pos_m, self.kappa_speed_mps)

    def worst_case(self, observation: Any, active: Any = None) -> WorstCaseState:
        """The worst-case state (torch tensors) of observation rows."""
        tensor, _ = self._rows(observation)
        return worst_case_state(self.layout, tensor, self.R_max, self.kappa_pos_m,
                                self.kappa_speed_mps, self.alpha_s, self.solver,
                                _active(active, tensor))

    def filter(self, observation: Any, active: Any = None) -> Any:
        """``o*`` of the same shape and kind as ``observation``."""
        tensor, numpy = self._rows(observation)
        out = worst_case_observation(self.layout, tensor, self.R_max, self.kappa_pos_m,
                                     self.kappa_speed_mps, self.alpha_s, self.solver,
                                     _active(active, tensor))
        return _out(out, numpy)


@dataclass(frozen=True)
class CBFReport:
    """What :meth:`CBFSafetyFilter.filter` decided, per aircraft (arrays of the input kind).

    Attributes:
        nominal_action: ``(..., N)`` the policy's codes.
        action: ``(..., N)`` filtered codes.
        overridden: ``(..., N)`` bool, active aircraft whose action was changed.
        infeasible: ``(..., N)`` bool, active aircraft for which no action was safe.
        min_barrier: ``(..., N)`` lowest worst-case barrier over intruders (m^2; ``inf``
            without an intruder in view or when inactive).
        slack: ``(..., N, 3)`` worst DT-CBF slack per action code (m^2).
        active: ``(..., N)`` bool, the aircraft that were decisions (the rate denominator).
    """

    nominal_action: Any
    action: Any
    overridden: Any
    infeasible: Any
    min_barrier: Any
    slack: Any
    active: Any

    @property
    def decisions(self) -> int:
        """Number of active-aircraft decisions in this report."""
        return int(self.active.sum())


class CBFSafetyFilter(_Base):
    """DT-CBF action filter (Algorithm 1, all intruders in view; see
    :mod:`uas_sep_env.filters.cbf` for the prediction and the tie-breaking rule).

    Args:
        R_max: Assumed degradation bound in [0, 1]; number or per-row tensor.
        alpha_s: Barrier weight in s (> 0).
        gamma: Barrier decay rate in the open interval (0, 1).
        solver: ``"paper"`` or ``"exact"`` worst-case state.
        kappa_pos_m, kappa_speed_mps, layout: as for :class:`GNSSDegrader`.
    """

    def __init__(self, R_max: Parameter, alpha_s: Parameter = 5.0, gamma: Parameter = 0.2,
                 solver: str = "paper", kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                 layout: ObservationLayout | None = None) -> None:
        super().__init__(kappa_pos_m, kappa_speed_mps, alpha_s, layout)
        self.R_max = check_parameter(R_max, "R_max", "unit")
        self.gamma = check_parameter(gamma, "gamma", "open_unit")
        self.solver = check_choice(solver, "solver", SOLVERS)

    def assess(self, observation: torch.Tensor, active: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Tensor-level, action-independent part of a decision: ``(slack (..., N, 3),
        min_barrier (..., N), active (..., N))`` (``inf`` barrier for inactive rows)."""
        return cbf_assessment(self.layout, observation, self.R_max, self.kappa_pos_m,
                              self.kappa_speed_mps, self.alpha_s, self.gamma, self.solver, active)

    def decide(self, observation: torch.Tensor, nominal_action: torch.Tensor,
               active: torch.Tensor | None = None) -> CBFDecision:
        """Tensor-level decision (no conversions, no validation of the action codes)."""
        return cbf_filter(self.layout, observation, nominal_action, self.R_max, self.kappa_pos_m,
                          self.kappa_speed_mps, self.alpha_s, self.gamma, self.solver, active)

    def filter(self, observation: Any, nominal_action: Any,
               active: Any = None) -> tuple[Any, CBFReport]:
        """Filter the policy's codes against ``observation`` (what the policy saw).

        Args:
            observation: ``(..., N, F)`` rows.
            nominal_action: ``(..., N)`` integer codes in {0, 1, 2}.
            active: Optional ``(..., N)`` bool mask of flying aircraft.

        Returns:
            ``(action, report)``: filtered codes (int64, same kind as ``observation``) and a
            :class:`CBFReport`.
        """
        tensor, numpy = self._rows(observation)
        codes = check_action_codes(nominal_action, tuple(tensor.shape[:-1]), "nominal_action")
        if not isinstance(codes, torch.Tensor):
            codes = torch.from_numpy(np.asarray(codes, dtype=np.int64))
        d = self.decide(tensor, codes.to(tensor.device), _active(active, tensor))
        fields = (d.nominal_action, d.action, d.overridden, d.infeasible, d.min_barrier, d.slack,
                  d.active)
        report = CBFReport(*(_out(x, numpy) for x in fields))
        return report.action, report

