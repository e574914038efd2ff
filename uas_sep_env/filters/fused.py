"""Torch-side entry to the fused pair kernels (:mod:`uas_sep_env.filters.pair_kernel`).

:func:`use_fused` decides per call whether the fused kernel runs (``kernel="auto"``: on the
CPU when numba is installed and the case is covered, else the torch functions); the
``*_fused`` functions take the same inputs as their torch counterparts and return the same
values. Parameters are prepared here exactly as the torch functions prepare them (numbers in
Python doubles, tensors with torch), so every coefficient has the same rounding.
"""

from __future__ import annotations

import math
import threading
from typing import Any, NamedTuple

import numpy as np
import torch

from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, NMAC_DISTANCE_M, SPEED_STEP_MPS
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.buffers import RecycledBuffers

from . import pair_kernel
from .pairs import PairList, SlotIndex, flat_active, scan_slots
from .params import Parameter, flat_parameter

__all__ = ["KERNELS", "use_fused", "adversarial_fused", "adversarial_row_rates",
           "uniform_row_rates", "per_row", "uniform_fused", "paper_filter_rates",
           "FusedWorstCase", "paper_worst_case_fused", "cbf_slack_fused", "decide_fused"]

KERNELS: tuple[str, ...] = ("auto", "torch", "fused")
"""Names accepted by ``kernel``: ``"torch"`` (the reference operators), ``"fused"`` (one
numba pass on the CPU; same results) or ``"auto"`` (fused where it applies)."""

_D_SAFE_SQ = NMAC_DISTANCE_M**2


def use_fused(kernel: str, observation: torch.Tensor, covered: bool = True,
              parameters: tuple[Parameter | None, ...] = ()) -> bool:
    """Whether this call runs the fused kernel.

    Args:
        kernel: One of :data:`KERNELS`.
        observation: The rows the call acts on.
        covered: The call's options are ones the kernel implements (e.g. ``solver="paper"``).
        parameters: The call's parameters (numbers or tensors).

    Raises:
        ValueError: an unknown ``kernel``, or ``"fused"`` where it cannot run.
    """
    if not isinstance(kernel, str) or kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
    if kernel == "torch":
        return False
    on_cpu = observation.is_cpu
    gradients = observation.requires_grad
    for p in parameters:
        if isinstance(p, torch.Tensor):
            on_cpu, gradients = on_cpu and p.is_cpu, gradients or p.requires_grad
    why = None
    if not pair_kernel.AVAILABLE:
        why = "numba is not installed"
    elif not on_cpu:
        why = "it runs on the CPU"
    elif observation.dtype not in (torch.float32, torch.float64):
        why = f"it handles float32 and float64 rows, not {observation.dtype}"
    elif gradients:
        why = "it does not propagate gradients"
    elif not covered:
        why = "this call's options take the torch path (see uas_sep_env.filters.pair_kernel)"
    if why is None:
        return True
    if kernel == "fused":
        raise ValueError(f"kernel='fused' is not available for this call: {why}")
    return False


class _Workspace(threading.local):
    """Per-thread work arrays reused from call to call (they never leave a call), and pools
    for the outputs a call hands out (reused only once nobody references them)."""

    def __init__(self) -> None:
        self.arrays: dict[tuple[str, np.dtype], np.ndarray] = {}
        self.outputs = RecycledBuffers(keep=8)

    def scratch(self, name: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        dtype = np.dtype(dtype)
        numel = math.prod(shape)
        buffer = self.arrays.get((name, dtype))
        if buffer is None or buffer.size < numel:
            buffer = np.empty(max(numel, 2 * (buffer.size if buffer is not None else 0), 64), dtype)
            self.arrays[(name, dtype)] = buffer
        return buffer[:numel].reshape(shape)

    def output(self, numel: int, value: float | None, dtype: torch.dtype) -> torch.Tensor:
        """A ``(numel,)`` CPU output filled with ``value`` (``None``: left undefined)."""
        if not self.outputs.recycles(numel, dtype):  # small: NumPy is the cheapest
            if value is None:
                return torch.from_numpy(np.empty(numel, _OUTPUT_DTYPES[dtype]))
            return torch.from_numpy(np.full(numel, value, _OUTPUT_DTYPES[dtype]))
        if value is None:
            return self.outputs.empty(numel, dtype, _CPU)
        return self.outputs.full(numel, value, dtype, _CPU)


_OUTPUT_DTYPES = {torch.float32: np.float32, torch.float64: np.float64, torch.int64: np.int64}
_CPU = torch.device("cpu")


class _Pairs(NamedTuple):
    """The pairs a kernel walks (NumPy): index, gathered columns and heading directions."""

    row: np.ndarray
    slot: np.ndarray
    group: np.ndarray
    values: np.ndarray
    directions: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    num_rows: int


_WORKSPACE = _Workspace()


_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


def _numpy(t: torch.Tensor) -> np.ndarray:
    """A NumPy view (a contiguous copy if strided) of a CPU tensor without gradient."""
    return (t if t.is_contiguous() else t.contiguous()).numpy()


def _pairs(layout: ObservationLayout, flat: torch.Tensor, storage: np.ndarray, num_aircraft: int,
           pairs: PairList | None, index: SlotIndex | None) -> _Pairs:
    """The pairs of flat rows ``(R, F)`` (those of ``pairs``, else the slot index, else a
    scan of the validity flags), their columns gathered in one pass and the cosines and sines
    of both headings taken by torch in one call each (elementwise and position-independent,
    so equal to :class:`PairList`'s)."""
    row, slot, group = _slot_index(layout, flat, num_aircraft, pairs, index)
    row_np, slot_np = _numpy(row), _numpy(slot)
    scratch = _WORKSPACE.scratch
    values, headings = pair_kernel.gather_pairs(storage, flat.shape[1], row_np, slot_np, _columns(layout),
                                                scratch)
    angles = torch.from_numpy(headings)
    cos = scratch("cos", headings.shape, headings.dtype)
    sin = scratch("sin", headings.shape, headings.dtype)
    torch.cos(angles, out=torch.from_numpy(cos))
    torch.sin(angles, out=torch.from_numpy(sin))
    return _Pairs(row_np, slot_np, _numpy(group), values, (cos[0], sin[0], cos[1], sin[1]), flat.shape[0])


def _slot_index(layout: ObservationLayout, flat: torch.Tensor, num_aircraft: int,
                pairs: PairList | None, index: SlotIndex | None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(row, slot, group)`` of the valid slots of flat rows ``(R, F)``: those of ``pairs``,
    else of the slot index, else a scan of the validity flags."""
    if pairs is not None:
        return pairs.row, pairs.slot, pairs.group
    if index is not None:
        return index.row, index.slot, index.group
    row, slot = scan_slots(layout, flat)
    return row, slot, torch.div(row, num_aircraft, rounding_mode="floor")


def _coefficient(value: Parameter, dtype: torch.dtype) -> tuple[np.ndarray, int]:
    """A coefficient as ``(values, mode)``: a number or 0-d tensor (mode 0), one value per
    batch row (mode 1)."""
    if isinstance(value, torch.Tensor):
        mode = 0 if value.ndim == 0 else 1
        return _numpy(value.to(dtype).reshape(-1)), mode
    return np.array([value], dtype=_NUMPY_DTYPES[dtype]), 0


def _same_mode(dtype: torch.dtype, *values: Parameter) -> tuple:
    """Coefficients derived from one parameter as ``(*values, mode)`` (one mode for all)."""
    parts = [_coefficient(v, dtype) for v in values]
    return (*(p[0] for p in parts), parts[0][1])


_COLUMNS: dict[int, tuple[ObservationLayout, np.ndarray]] = {}


def _columns(layout: ObservationLayout) -> np.ndarray:
    """The int64 column positions of :data:`~uas_sep_env.filters.pair_kernel.COLUMNS`, kept
    per layout object (hashing the frozen layout, its features included, would cost more
    than a small kernel call)."""
    kept = _COLUMNS.get(id(layout))
    if kept is not None and kept[0] is layout:
        return kept[1]
    columns = np.array([layout.own_size, layout.intruder_size, layout.intruder_index("rel_east"),
                        layout.intruder_index("rel_north"), layout.intruder_index("speed"),
                        layout.own_index("speed"), layout.own_index("distance_to_goal"),
                        layout.own_index("heading"), layout.intruder_index("heading")], dtype=np.int64)
    if len(_COLUMNS) >= 64:
        _COLUMNS.clear()
    _COLUMNS[id(layout)] = (layout, columns)  # the layout held, so its id is not reused
    return columns


def _flat_rows(observation: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
    """``(R, F)`` rows of a contiguous observation and the NumPy view of its storage."""
    f = observation.shape[-1]
    rows = observation.view(-1, f)
    return rows, rows.detach().numpy().reshape(-1)


def adversarial_fused(layout: ObservationLayout, out: torch.Tensor, R: Parameter,
                      kappa_pos_m: float, kappa_speed_mps: float, hide: bool, alpha_s: Parameter,
                      pairs: PairList | None, index: SlotIndex | None,
                      stream_base: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`~uas_sep_env.filters.degradation.adversarial_observation` written into ``out``
    (contiguous, owned) in place; with ``stream_base`` (``(B,)`` int64, each batch row's
    ``hash(key, step)``) the R-contamination model of
    :func:`~uas_sep_env.filters.degradation.contaminated_observation` instead."""
    rows, storage = _flat_rows(out)
    source = _pairs(layout, rows, storage, out.shape[-2], pairs, index)
    batch_shape, dtype = out.shape[:-2], out.dtype
    alpha = _coefficient(flat_parameter(alpha_s, batch_shape, out, "alpha_s"), dtype)
    flat_rate = flat_parameter(R, batch_shape, out, "R")
    rate = contamination = None
    if stream_base is not None:
        contamination = (_numpy(stream_base), out.shape[-2], _coefficient(flat_rate, dtype), kappa_pos_m,
                         kappa_speed_mps)
    else:
        rate = _adversarial_rates(flat_rate, kappa_pos_m, kappa_speed_mps, hide, dtype)
    pair_kernel.adversarial_pairs(storage, rows.shape[1], source.row, source.slot, source.group,
                                  _columns(layout), source.values, source.directions, rate, alpha, hide,
                                  _D_SAFE_SQ, _WORKSPACE.scratch, contamination)
    return out


def _adversarial_rates(flat_rate: Parameter, kappa_pos_m: float, kappa_speed_mps: float, hide: bool,
                       dtype: torch.dtype) -> tuple:
    """``(2 d R kappa_p, d R kappa_v, R kappa_p, mode)`` of the adversarial model, prepared as
    the torch function prepares them (``d = +1`` hides danger)."""
    direction = 1.0 if hide else -1.0
    dp, dv = flat_rate * kappa_pos_m, flat_rate * kappa_speed_mps
    return _same_mode(dtype, (2.0 * direction) * dp, direction * dv, dp)


def _flat_rows_parameter(value: Parameter, name: str, num_rows: int, dtype: torch.dtype) -> Parameter:
    """A parameter over ``num_rows`` batch rows, as :func:`flat_parameter` gives it for rows
    of ``dtype``."""
    return flat_parameter(value, torch.Size([num_rows]), torch.empty(0, dtype=dtype), name)


def _spread(values: tuple[np.ndarray, ...], mode: int, num_rows: int, dtype: torch.dtype) -> np.ndarray:
    """``(len(values), B)``: coefficients in one mode (:func:`_same_mode`), one column per
    batch row."""
    out = np.empty((len(values), num_rows), _NUMPY_DTYPES[dtype])
    for target, value in zip(out, values, strict=True):
        target[:] = value[0] if mode == 0 else value
    return out


def per_row(value: Parameter, name: str, num_rows: int, dtype: torch.dtype) -> np.ndarray:
    """``(B,)`` values of a stage parameter in ``dtype``, as the fused kernels read it
    (a number through a Python double, a tensor through torch)."""
    values, mode = _coefficient(_flat_rows_parameter(value, name, num_rows, dtype), dtype)
    return _spread((values,), mode, num_rows, dtype)[0]


def adversarial_row_rates(R: Parameter, kappa_pos_m: float, kappa_speed_mps: float, hide: bool,
                          num_rows: int, dtype: torch.dtype) -> np.ndarray:
    """``(3, B)`` per batch row: ``2 d R kappa_p``, ``d R kappa_v`` and ``R kappa_p`` in
    ``dtype``, with the roundings :func:`adversarial_fused` gives them (the rates of
    :class:`~uas_sep_env.simulator.sensing_threat.SensingThreat`)."""
    flat = _flat_rows_parameter(R, "R", num_rows, dtype)
    *rates, mode = _adversarial_rates(flat, kappa_pos_m, kappa_speed_mps, hide, dtype)
    return _spread(tuple(rates), mode, num_rows, dtype)


def uniform_row_rates(R: Parameter, kappa_pos_m: float, kappa_speed_mps: float, num_rows: int,
                      dtype: torch.dtype) -> np.ndarray:
    """``(2, B)`` per batch row: ``R kappa_p`` and ``R kappa_v`` in ``dtype``, with the
    roundings :func:`uniform_fused` gives them (the rates of the uniform model's
    :class:`~uas_sep_env.simulator.sensing_threat.SensingThreat`)."""
    flat = _flat_rows_parameter(R, "R", num_rows, dtype)
    *rates, mode = _same_mode(dtype, flat * kappa_pos_m, flat * kappa_speed_mps)
    return _spread(tuple(rates), mode, num_rows, dtype)


def paper_filter_rates(R_max: Parameter, kappa_pos_m: float, kappa_speed_mps: float, alpha_s: Parameter,
                       gamma: Parameter | None, step_s: float, num_rows: int, dtype: torch.dtype) -> np.ndarray:
    """``(7, B)`` per batch row, in ``dtype``: the paper worst case's ``2 R_max kappa_p``,
    ``R_max kappa_v`` and ``alpha_s`` with the roundings :func:`paper_worst_case_fused` gives
    them, then the CBF slack's ``2 dt + alpha_s``, ``alpha_s dt``, ``dt^2 + alpha_s dt`` and
    ``1 - gamma`` with those of :func:`cbf_slack_fused` (zeros for ``gamma=None``, an
    observation filter): the rates of :class:`~uas_sep_env.simulator.sensing_filter.SensingFilter`."""
    rate = _flat_rows_parameter(R_max, "R_max", num_rows, dtype)
    dp, dv = rate * kappa_pos_m, rate * kappa_speed_mps
    *bounds, mode = _same_mode(dtype, 2.0 * dp, dv)
    out = np.zeros((7, num_rows), _NUMPY_DTYPES[dtype])
    out[:2] = _spread(tuple(bounds), mode, num_rows, dtype)
    alpha = _flat_rows_parameter(alpha_s, "alpha_s", num_rows, dtype)
    values, mode = _coefficient(alpha, dtype)
    out[2] = _spread((values,), mode, num_rows, dtype)[0]
    if gamma is not None:
        *terms, mode = _same_mode(dtype, 2.0 * step_s + alpha, alpha * step_s, step_s * step_s + alpha * step_s)
        out[3:6] = _spread(tuple(terms), mode, num_rows, dtype)
        decay, mode = _coefficient(1.0 - _flat_rows_parameter(gamma, "gamma", num_rows, dtype), dtype)
        out[6] = _spread((decay,), mode, num_rows, dtype)[0]
    return out


def uniform_fused(layout: ObservationLayout, out: torch.Tensor, R: Parameter, kappa_pos_m: float,
                  kappa_speed_mps: float, active: torch.Tensor | None, pairs: PairList | None,
                  index: SlotIndex | None, stream_base: torch.Tensor) -> torch.Tensor:
    """:func:`~uas_sep_env.filters.degradation.uniform_observation` written into ``out``
    (contiguous, owned) in place; ``stream_base``: ``(B,)`` int64 ``hash(key, step)``."""
    rows, storage = _flat_rows(out)
    row, slot, group = _slot_index(layout, rows, out.shape[-2], pairs, index)
    flying = flat_active(active, out) if active is not None else rows[:, layout.own_index("speed")] != 0
    flat_rate = flat_parameter(R, out.shape[:-2], out, "R")
    position, speed, mode = _same_mode(out.dtype, flat_rate * kappa_pos_m, flat_rate * kappa_speed_mps)
    pair_kernel.uniform_pairs(storage, rows.shape[1], _numpy(row), _numpy(slot), _numpy(group), _columns(layout),
                              _numpy(flying), out.shape[-2], _numpy(stream_base), (position, mode),
                              (speed, mode), _WORKSPACE.scratch)
    return out


class FusedWorstCase(NamedTuple):
    """The paper's worst-case state from the fused kernel (NumPy work arrays, flat over the
    pairs: see :func:`~uas_sep_env.filters.pair_kernel.paper_worst_case_pairs`)."""

    pairs: _Pairs
    state: tuple[np.ndarray, np.ndarray, np.ndarray]


def paper_worst_case_fused(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter,
                           kappa_pos_m: float, kappa_speed_mps: float, alpha_s: Parameter,
                           pairs: PairList | None, index: SlotIndex | None,
                           write: bool) -> FusedWorstCase:
    """``solver="paper"`` worst case (exact headings, per-batch-row bounds) of contiguous rows;
    with ``write`` the corrected observation ``o*`` is written into ``observation``."""
    rows, storage = _flat_rows(observation)
    source = _pairs(layout, rows, storage, observation.shape[-2], pairs, index)
    batch_shape, dtype = observation.shape[:-2], observation.dtype
    rate = flat_parameter(R_max, batch_shape, observation, "R_max")
    dp, dv = rate * kappa_pos_m, rate * kappa_speed_mps
    alpha = _coefficient(flat_parameter(alpha_s, batch_shape, observation, "alpha_s"), dtype)
    row_speed = _WORKSPACE.scratch("row_speed", (rows.shape[0],), storage.dtype)
    state = pair_kernel.paper_worst_case_pairs(
        storage, rows.shape[1], source.row, source.slot, source.group, _columns(layout), source.values,
        source.directions, _same_mode(dtype, 2.0 * dp, dv), alpha, _D_SAFE_SQ, write, row_speed,
        _WORKSPACE.scratch)
    return FusedWorstCase(source, state)


def cbf_slack_fused(worst: FusedWorstCase, batch_shape: torch.Size, like: torch.Tensor,
                    alpha_s: Parameter, gamma: Parameter, step_s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(worst slack (R, 3), min barrier (R,))`` of :func:`~uas_sep_env.filters.cbf.cbf_slack`
    at the fused worst case (``+inf`` for rows without pairs)."""
    dtype = like.dtype
    alpha = flat_parameter(alpha_s, batch_shape, like, "alpha_s")
    gamma_flat = flat_parameter(gamma, batch_shape, like, "gamma")
    alpha_terms = _same_mode(dtype, 2.0 * step_s + alpha, alpha * step_s, step_s * step_s + alpha * step_s)
    law = np.array([-SPEED_STEP_MPS, 0.0, SPEED_STEP_MPS, MIN_SPEED_MPS, MAX_SPEED_MPS]).astype(_NUMPY_DTYPES[dtype])
    p = worst.pairs
    slack = _WORKSPACE.output(p.num_rows * 3, float("inf"), dtype)
    least = _WORKSPACE.output(p.num_rows, float("inf"), dtype)
    pair_kernel.cbf_slack_pairs(p.row, p.group, p.directions, worst.state, step_s, alpha_terms,
                                _coefficient(1.0 - gamma_flat, dtype), law, _D_SAFE_SQ,
                                slack.numpy().reshape(p.num_rows, 3), least.numpy(), _WORKSPACE.scratch)
    return slack.view(p.num_rows, 3), least


def decide_fused(slack: torch.Tensor, nominal: torch.Tensor, active: torch.Tensor,
                 least_violating: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`~uas_sep_env.filters.cbf.select_action`'s choice and the override mask in one
    pass: ``(action, overridden, infeasible)`` of ``nominal``'s shape (``slack`` ``(..., N,
    3)``, ``nominal`` long and ``active`` bool ``(..., N)``)."""
    shape, numel = nominal.shape, nominal.numel()
    action = _WORKSPACE.output(numel, None, torch.int64)  # every element is written
    overridden, infeasible = np.empty(numel, dtype=np.bool_), np.empty(numel, dtype=np.bool_)
    pair_kernel.decide_actions(_numpy(slack).reshape(numel, 3), _numpy(nominal).reshape(numel),
                               _numpy(active).reshape(numel), least_violating, action.numpy(), overridden,
                               infeasible)
    return action.view(shape), torch.from_numpy(overridden).view(shape), torch.from_numpy(infeasible).view(shape)
