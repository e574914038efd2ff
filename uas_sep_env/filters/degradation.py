"""GNSS degradation of observations (seed paper, "GNSS Degradation Model"): the math of the
row-wise threat models, as pure batched functions.

.. math::

    o = (1 - R)\\, s + R\\, \\xi, \\qquad \\|\\xi - s\\|_\\infty \\le \\kappa,
    \\quad \\kappa_x = \\kappa_y = \\kappa_p = 60\\ \\mathrm{m}, \\ \\kappa_v = 2\\ \\mathrm{m/s},

so every degraded aircraft quantity lies within ``R kappa`` of the truth (``kappa`` is a
:class:`~uas_sep_env.bounds.GNSSBounds`). Headings, previous actions and slot validity
(Remote ID reception) are exact. Three models, each observer's row degraded on its own
(row ``i`` is what aircraft ``i`` receives); the per-aircraft, time-correlated models of
:mod:`uas_sep_env.stages.threats` build on the same layout helpers.

:func:`adversarial_observation` (stage ``"adversarial"``, the paper's evaluation model)
    ``xi`` is chosen by an adversary. With ``adversary="hide_danger"`` (the paper's), for
    every intruder slot both aircraft are displaced by ``R kappa_p`` per axis *away* from
    each other, so the observed relative position is ``r~ = r + 2 R kappa_p sign(r)``
    (``r = p_i - p_j``; ``sign(0)`` is taken as ``+1`` so a zero component is inflated too),
    and speeds are pushed by ``R kappa_v`` so the pair looks diverging, maximising
    ``r~ . v~_rel``: ``v~_j = v_j - R kappa_v sign(r~ . d_j)`` per slot. Quantities that
    appear once per row are perturbed against the **most critical intruder** ``c`` (lowest
    *true* barrier ``h`` with weight ``alpha_s``): ``v~_i = v_i + R kappa_v sign(r~_c . d_i)``,
    and the distance to goal, a scalar with its own bound ``kappa_p``, moves with the
    own-position displacement ``u = R kappa_p sign(r_c)`` projected on the heading:
    ``dg~ = dg - R kappa_p sign(u . d_i)``. Rows with no intruder in view keep their own
    quantities. ``adversary="show_danger"`` flips every direction (aircraft pushed toward
    each other, speeds made converging, ``sign(0) = 0``): a spoofed threat that provokes
    needless manoeuvres.
:func:`contaminated_observation` (stage ``"contamination"``, the R-contamination model
    used for training) each row is, independently with probability ``R``, the fully
    adversarial observation (``R = 1`` above), else the true one.
:func:`uniform_observation` (stage ``"uniform"``, benign) ``xi`` uniform in the ``kappa``
    box: independent errors ``U(-R kappa, R kappa)`` on the own position, each intruder's
    position, each speed and the distance to goal.

The random models are pure functions of their inputs: draws come from the counter-based
generator of :mod:`uas_sep_env.rng`, keyed by a per-batch-row ``key`` and ``step``
(``(...)`` int64 tensors over the batch shape), the aircraft slot and the intruder slot, so a
row's draws never depend on how rows are batched.

**Invariant (tested)**: per *aircraft quantity* the error is at most ``R kappa``. A relative
position is the difference of two positions, each within ``R kappa_p`` of the truth, so it
moves at most ``2 R kappa_p`` per axis; speeds move at most ``R kappa_v``; the distance to
goal at most ``R kappa_p`` (for the contamination model replace ``R`` by 1 in these bounds).
Slots keep their order (nearest by *true* distance first); a degraded position may sit up to
``2 R kappa_p`` beyond the sensing range, see :func:`degradation_margins`. Invalid slots and
inactive rows stay zero.
"""

from __future__ import annotations

import math

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import combine, mix64

from . import pair_kernel
from .barrier import barrier_xy
from .fused import adversarial_fused, uniform_fused, use_fused
from .pairs import PairList, SlotIndex, as_rows, read_pairs, segment_first_min, writable, write_pairs
from .params import Parameter

__all__ = [
    "ADVERSARIES", "adversarial_observation", "contaminated_observation",
    "uniform_observation", "degradation_margins", "pair_uniforms", "row_uniforms",
]

ADVERSARIES: tuple[str, ...] = ("hide_danger", "show_danger")
"""Names accepted by ``adversary`` (the adversarial and contamination models)."""

_GOLDEN = 0x9E3779B97F4A7C15 - 2**64


def _sign_nonzero(x: torch.Tensor) -> torch.Tensor:
    """``sign(x)`` with ``sign(0) = +1``."""
    return torch.sign(x) + (x == 0)


def _pairs(layout: ObservationLayout, observation: torch.Tensor, active: torch.Tensor | None,
           pairs: PairList | None, in_place: bool,
           index: SlotIndex | None = None) -> tuple[torch.Tensor, PairList]:
    """Where to write (``observation`` itself if ``in_place`` and possible, else a spare copy)
    and the pair list (``pairs`` reused when given: it must have been read from
    ``observation``)."""
    out = writable(observation, in_place)
    return out, (pairs if pairs is not None else read_pairs(layout, out, active, index))


def adversarial_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter, *,
                            bounds: GNSSBounds = PAPER_BOUNDS, adversary: str = "hide_danger",
                            alpha_s: Parameter = 5.0, active: torch.Tensor | None = None,
                            pairs: PairList | None = None, in_place: bool = False,
                            index: SlotIndex | None = None, kernel: str = "auto") -> torch.Tensor:
    """The deterministic, adversarial degradation ``o = s + R (xi - s)`` (module docstring).

    Args:
        layout: Observation layout.
        observation: ``(..., N, layout.size)`` true rows ``s``.
        R: Degradation intensity in [0, 1], number or tensor of the batch shape ``(...)``.
        bounds: ``kappa`` (position and speed bounds; heading is not perturbed here).
        adversary: ``"hide_danger"`` or ``"show_danger"``.
        alpha_s: Barrier weight (s) used to rank intruders by criticality.
        active: Optional ``(..., N)`` bool mask of flying aircraft.
        pairs: The pair list of ``observation``, if already read (e.g. from the core).
        in_place: Write into ``observation`` (the caller owns it and it has a spare element,
            see :func:`~uas_sep_env.filters.pairs.has_spare`) instead of a copy.
        index: The valid slots when known (the simulator's); saves scanning the flags.
        kernel: ``"auto"``, ``"torch"`` or ``"fused"`` (:mod:`~uas_sep_env.filters.fused`;
            the same result either way).

    Returns:
        ``(..., N, layout.size)`` degraded rows ``o``.
    """
    hide = check_adversary(adversary) == "hide_danger"
    if use_fused(kernel, as_rows(observation, layout), parameters=(R, alpha_s)):
        return adversarial_fused(layout, writable(observation, in_place), R, bounds.kappa_pos_m,
                                 bounds.kappa_speed_mps, hide, alpha_s, pairs, index)
    out, pairs = _pairs(layout, observation, active, pairs, in_place, index)
    return _adversarial(layout, out, pairs, pairs.pair_parameter(R, "R"), bounds, adversary, alpha_s)


def _adversarial(layout: ObservationLayout, observation: torch.Tensor, pairs: PairList,
                 rate: Parameter, bounds: GNSSBounds, adversary: str,
                 alpha_s: Parameter) -> torch.Tensor:
    """:func:`adversarial_observation` with a per-pair (or scalar) intensity ``rate``, written
    in place into ``observation``, a :func:`spare_copy` the pairs were read from."""
    hide = check_adversary(adversary) == "hide_danger"
    direction = 1.0 if hide else -1.0
    dp, dv = rate * bounds.kappa_pos_m, rate * bounds.kappa_speed_mps
    sign = _sign_nonzero if hide else torch.sign
    sx, sy = sign(pairs.r_east), sign(pairs.r_north)
    rx, ry = pairs.r_east + (2.0 * direction) * dp * sx, pairs.r_north + (2.0 * direction) * dp * sy
    (ci, si), (cj, sj) = pairs.own_direction, pairs.direction
    # Intruder speeds: maximise (hide) or minimise (show) r~ . v~_rel per slot.
    speed = pairs.speed - direction * dv * torch.sign(rx * cj + ry * sj)
    # Own quantities against the most critical intruder by the true barrier.
    alpha = pairs.pair_parameter(alpha_s, "alpha_s")
    h_true = barrier_xy(pairs.r_east, pairs.r_north, *pairs.relative_velocity(), alpha)
    critical = segment_first_min(h_true, pairs)
    own = pairs.own_speed + direction * dv * torch.sign(rx * ci + ry * si)
    # The own displacement is direction * R kappa_p * (sx, sy); project it on the heading.
    goal = pairs.gather_row(pairs.row_goal) - dp * torch.sign(direction * (sx * ci + sy * si))
    return write_pairs(layout, observation, pairs, rx, ry, speed, own, goal, own_from=critical,
                       out=observation)


def _stream_base(key: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """``(B,)`` int64 ``hash(key_b, step_b)``: the base of every draw of batch row ``b``
    (on the CPU one compiled pass, :func:`~uas_sep_env.filters.pair_kernel.stream_bases`,
    equal to :func:`~uas_sep_env.rng.combine`)."""
    key, step = key.reshape(-1).to(torch.int64), step.reshape(-1).to(torch.int64)
    if pair_kernel.AVAILABLE and key.is_cpu and step.is_cpu and key.shape == step.shape:
        return torch.from_numpy(pair_kernel.stream_bases(key.numpy(), None, step.numpy()))
    return combine(key, step)


def _check_stream(key: torch.Tensor, step: torch.Tensor, observation: torch.Tensor) -> None:
    """``key`` and ``step`` give one stream per batch row of ``(..., N, F)`` rows.

    Raises:
        ValueError: they do not have one entry (after broadcasting) per batch row.
    """
    batch = observation.numel() // (observation.shape[-1] * observation.shape[-2])
    try:
        entries = math.prod(torch.broadcast_shapes((key.numel(),), (step.numel(),)))
    except RuntimeError:
        entries = -1
    if entries != batch:
        raise ValueError(f"key and step must have one entry per batch row ({batch}), got shapes "
                         f"{tuple(key.shape)} and {tuple(step.shape)}")


def _draw(base: torch.Tensor, code: torch.Tensor, draws: int, dtype: torch.dtype) -> torch.Tensor:
    """``(len(code), draws)`` uniforms in ``[0, 1)``: the SplitMix64 output for the counter
    ``base + (code * draws + d + 1) * golden`` (one finaliser per number, as SplitMix64
    itself), a pure function of the per-element base and code."""
    counter = (code * draws).unsqueeze(-1) + torch.arange(1, draws + 1, device=base.device)
    h = mix64(base.unsqueeze(-1) + counter * _GOLDEN)
    bits = 53 if dtype == torch.float64 else 24
    top = torch.bitwise_and(torch.bitwise_right_shift(h, 64 - bits), (1 << bits) - 1)
    return top.to(dtype) * (2.0 ** -bits)


def row_uniforms(pairs: PairList, key: torch.Tensor, step: torch.Tensor, draws: int,
                 dtype: torch.dtype, rows: torch.Tensor | None = None) -> torch.Tensor:
    """``(len(rows), draws)`` uniforms for observation rows ``rows`` (flat indices; all rows
    if ``None``): a pure function of ``(key_b, step_b, aircraft n, draw d)`` (see
    :mod:`uas_sep_env.rng`)."""
    n = pairs.num_aircraft
    base = _stream_base(key, step)
    if rows is None:
        rows = torch.arange(pairs.num_rows, device=base.device)
    group = torch.div(rows, n, rounding_mode="floor")
    return _draw(base.index_select(0, group), rows - group * n, draws, dtype)


def pair_uniforms(pairs: PairList, key: torch.Tensor, step: torch.Tensor, draws: int,
                  dtype: torch.dtype) -> torch.Tensor:
    """``(Q, draws)`` uniforms per valid (observer, slot) pair, a pure function of
    ``(key_b, step_b, aircraft n, slot k, draw d)``."""
    n = pairs.num_aircraft
    base = _stream_base(key, step).index_select(0, pairs.group)
    aircraft = pairs.row - pairs.group * n
    return _draw(base, (aircraft + 1) * 4096 + pairs.slot, draws, dtype)


def contaminated_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter, *,
                             key: torch.Tensor, step: torch.Tensor,
                             bounds: GNSSBounds = PAPER_BOUNDS, adversary: str = "hide_danger",
                             alpha_s: Parameter = 5.0, active: torch.Tensor | None = None,
                             pairs: PairList | None = None, in_place: bool = False,
                             index: SlotIndex | None = None, kernel: str = "auto") -> torch.Tensor:
    """R-contamination: each row is, with probability ``R``, the fully adversarial row
    (:func:`adversarial_observation` at ``R = 1``), else the true row.

    Args:
        key, step: ``(...)`` int64 per batch row: the random stream and its counter (one
            uniform per observation row is drawn from ``(key, step, aircraft)``).
        Others as for :func:`adversarial_observation`.
    """
    hide = check_adversary(adversary) == "hide_danger"
    _check_stream(key, step, as_rows(observation, layout))
    if use_fused(kernel, observation, parameters=(R, alpha_s)):
        return adversarial_fused(layout, writable(observation, in_place), R, bounds.kappa_pos_m,
                                 bounds.kappa_speed_mps, hide, alpha_s, pairs, index,
                                 stream_base=_stream_base(key, step))
    out, pairs = _pairs(layout, observation, active, pairs, in_place, index)
    # One uniform per observation row, evaluated at each pair's row (the same value for
    # every pair of a row: the draw depends on the row alone).
    u = row_uniforms(pairs, key, step, 1, observation.dtype, rows=pairs.row).squeeze(-1)
    # A hit row is degraded at intensity 1, the others at 0 (unchanged).
    hit = (u < pairs.pair_parameter(R, "R")).to(observation.dtype)
    return _adversarial(layout, out, pairs, hit, bounds, adversary, alpha_s)


def uniform_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter, *,
                        key: torch.Tensor, step: torch.Tensor, bounds: GNSSBounds = PAPER_BOUNDS,
                        active: torch.Tensor | None = None,
                        pairs: PairList | None = None, in_place: bool = False,
                        index: SlotIndex | None = None, kernel: str = "auto") -> torch.Tensor:
    """Benign degradation: ``xi - s`` uniform in the ``kappa`` box, so ``o - s`` is uniform in
    ``[-R kappa, R kappa]`` for the own position, each intruder's position, each speed and
    the distance to goal, all independent.

    Draws 4 uniforms per row (own east, north, speed, goal) and 3 per valid pair (intruder
    east, north, speed) from ``(key, step)``. Other arguments as for
    :func:`adversarial_observation`.
    """
    _check_stream(key, step, as_rows(observation, layout))
    if use_fused(kernel, observation, parameters=(R,)):
        return uniform_fused(layout, writable(observation, in_place), R, bounds.kappa_pos_m,
                             bounds.kappa_speed_mps, active, pairs, index, _stream_base(key, step))
    out, pairs = _pairs(layout, observation, active, pairs, in_place, index)
    flying = torch.nonzero(pairs.active).squeeze(-1)  # own errors only where someone flies
    own = torch.zeros(pairs.num_rows, 4, dtype=observation.dtype, device=observation.device)
    own[flying] = row_uniforms(pairs, key, step, 4, observation.dtype, rows=flying) * 2.0 - 1.0
    slot = pair_uniforms(pairs, key, step, 3, observation.dtype) * 2.0 - 1.0
    row_rate, pair_rate = pairs.row_parameter(R, "R"), pairs.pair_parameter(R, "R")
    kp, kv = bounds.kappa_pos_m, bounds.kappa_speed_mps
    own_east = pairs.gather_row(own[:, 0] * (row_rate * kp))
    own_north = pairs.gather_row(own[:, 1] * (row_rate * kp))
    # r = p_i - p_j: the own error enters with +, the intruder's with -.
    dp = pair_rate * kp
    rx = pairs.r_east + own_east - slot[:, 0] * dp
    ry = pairs.r_north + own_north - slot[:, 1] * dp
    speed = pairs.speed + slot[:, 2] * (pair_rate * kv)
    row_speed = pairs.row_speed + own[:, 2] * (row_rate * kv)
    row_goal = pairs.row_goal + own[:, 3] * (row_rate * kp)
    return write_pairs(layout, out, pairs, rx, ry, speed, row_speed, row_goal, out=out)


def check_adversary(name: str) -> str:
    """``name`` if it is one of :data:`ADVERSARIES`, else ``ValueError``/``TypeError``."""
    if not isinstance(name, str):
        raise TypeError(f"adversary must be a string, one of {ADVERSARIES}, got {name!r}")
    if name not in ADVERSARIES:
        raise ValueError(f"unknown adversary {name!r}; choose one of {ADVERSARIES}")
    return name


def degradation_margins(R_max: float, bounds: GNSSBounds = PAPER_BOUNDS,
                        full_when_positive: bool = False) -> tuple[float, float]:
    """Bound widening ``(position_margin_m, speed_margin_mps)`` for
    :meth:`~uas_sep_env.layout.ObservationLayout.with_margins` so that the declared bounds
    hold for degraded observations: relative positions move up to ``2 R kappa_p``, the
    distance to goal ``R kappa_p`` (covered by the same margin) and speeds ``R kappa_v``.

    Args:
        R_max: The largest ``R`` of any batch row.
        full_when_positive: The model applies the full ``kappa`` whenever ``R > 0``
            (R-contamination).
    """
    scale = (1.0 if R_max > 0 else 0.0) if full_when_positive else R_max
    return 2.0 * scale * bounds.kappa_pos_m, scale * bounds.kappa_speed_mps
