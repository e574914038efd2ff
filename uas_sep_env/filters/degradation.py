"""GNSS degradation of observations (seed paper, "GNSS Degradation Model").

.. math::

    o = (1 - R)\\, s + R\\, \\xi, \\qquad \\|\\xi - s\\|_\\infty \\le \\kappa,
    \\quad \\kappa_x = \\kappa_y = \\kappa_p = 60\\ \\mathrm{m}, \\ \\kappa_v = 2\\ \\mathrm{m/s},

so every degraded aircraft quantity lies within ``R kappa`` of the truth. Headings, previous
actions and slot validity (Remote ID reception) are exact. Three models:

``"deterministic"`` (:func:`adversarial_observation`, the paper's evaluation model)
    ``xi`` is chosen by an adversary. Each observer's row is degraded on its own (row ``i`` is
    what aircraft ``i`` receives). With ``adversary="hide_danger"`` (the paper's), for every
    intruder slot both aircraft are displaced by ``R kappa_p`` per axis *away* from each
    other, so the observed relative position is
    ``r~ = r + 2 R kappa_p sign(r)`` (``r = p_i - p_j``; ``sign(0)`` is taken as ``+1``
    so a zero component is inflated too), and speeds are pushed by ``R kappa_v`` so the pair
    looks diverging, maximising ``r~ . v~_rel``: ``v~_j = v_j - R kappa_v sign(r~ . d_j)``
    per slot. Quantities that appear once per row are perturbed against the **most critical
    intruder** ``c`` (lowest *true* barrier ``h`` with weight ``alpha_s``):
    ``v~_i = v_i + R kappa_v sign(r~_c . d_i)``, and the distance to goal, a scalar with its
    own bound ``kappa_p``, moves with the own-position displacement ``u = R kappa_p sign(r_c)``
    projected on the heading: ``dg~ = dg - R kappa_p sign(u . d_i)``. Rows with no intruder
    in view keep their own quantities. ``adversary="show_danger"`` flips every direction
    (aircraft pushed toward each other, speeds made converging, ``sign(0) = 0``): a spoofed
    threat that provokes needless manoeuvres.
``"probabilistic"`` (:func:`contaminated_observation`, the R-contamination model used for
    training) each row is, independently with probability ``R``, the fully adversarial
    observation (``R = 1`` above), else the true one.
``"uniform"`` (:func:`uniform_observation`, benign) ``xi`` uniform in the ``kappa`` box:
    independent errors ``U(-R kappa, R kappa)`` on the own position, each intruder's
    position, each speed and the distance to goal.

**Invariant (tested)**: per *aircraft quantity* the error is at most ``R kappa``. A relative
position is the difference of two positions, each within ``R kappa_p`` of the truth, so it
moves at most ``2 R kappa_p`` per axis; speeds move at most ``R kappa_v``; the distance to
goal at most ``R kappa_p`` (for ``"probabilistic"`` replace ``R`` by 1 in these bounds).
Slots keep their order (nearest by *true* distance first); a degraded position may sit up to
``2 R kappa_p`` beyond the sensing range, see :func:`degradation_margins`. Invalid slots and
inactive rows stay zero.
"""

from __future__ import annotations

import torch

from uas_sep_env.layout import ObservationLayout

from .barrier import barrier_xy
from .pairs import PairList, read_pairs, segment_first_min, spare_copy, write_pairs
from .params import Parameter

__all__ = [
    "MODELS", "ADVERSARIES", "adversarial_observation", "contaminated_observation",
    "uniform_observation", "degrade_observation", "degradation_margins",
]

MODELS: tuple[str, ...] = ("deterministic", "probabilistic", "uniform")
"""Names accepted by ``model``."""

ADVERSARIES: tuple[str, ...] = ("hide_danger", "show_danger")
"""Names accepted by ``adversary`` (used by the deterministic and probabilistic models)."""


def _sign_nonzero(x: torch.Tensor) -> torch.Tensor:
    """``sign(x)`` with ``sign(0) = +1``."""
    return torch.sign(x) + (x == 0)


def adversarial_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter,
                            kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                            adversary: str = "hide_danger", alpha_s: Parameter = 5.0,
                            active: torch.Tensor | None = None) -> torch.Tensor:
    """The deterministic, adversarial degradation ``o = s + R (xi - s)`` (module docstring).

    Args:
        layout: Observation layout.
        observation: ``(..., N, layout.size)`` true rows ``s``.
        R: Degradation intensity in [0, 1], number or tensor of the batch shape ``(...)``.
        kappa_pos_m, kappa_speed_mps: Perturbation bounds ``kappa_p`` (m), ``kappa_v`` (m/s).
        adversary: ``"hide_danger"`` or ``"show_danger"``.
        alpha_s: Barrier weight (s) used to rank intruders by criticality.
        active: Optional ``(..., N)`` bool mask of flying aircraft.

    Returns:
        ``(..., N, layout.size)`` degraded rows ``o``.
    """
    out = spare_copy(observation)
    pairs = read_pairs(layout, out, active)
    return _adversarial(layout, out, pairs, pairs.pair_parameter(R, "R"), kappa_pos_m,
                        kappa_speed_mps, adversary, alpha_s)


def _adversarial(layout: ObservationLayout, observation: torch.Tensor, pairs: PairList,
                 rate: Parameter, kappa_pos_m: float, kappa_speed_mps: float, adversary: str,
                 alpha_s: Parameter) -> torch.Tensor:
    """:func:`adversarial_observation` with a per-pair (or scalar) intensity ``rate``, written
    in place into ``observation``, a :func:`spare_copy` the pairs were read from."""
    hide = _adversary(adversary) == "hide_danger"
    direction = 1.0 if hide else -1.0
    dp, dv = rate * kappa_pos_m, rate * kappa_speed_mps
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


def contaminated_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter,
                             kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                             adversary: str = "hide_danger", alpha_s: Parameter = 5.0,
                             generator: torch.Generator | None = None,
                             active: torch.Tensor | None = None) -> torch.Tensor:
    """R-contamination: each row is, with probability ``R``, the fully adversarial row
    (:func:`adversarial_observation` at ``R = 1``), else the true row.

    One uniform draw per row, ``R`` rows in flat order, from ``generator`` (on the
    observation's device). Arguments as for :func:`adversarial_observation`.
    """
    out = spare_copy(observation)
    pairs = read_pairs(layout, out, active)
    u = torch.rand(pairs.num_rows, generator=generator, device=observation.device,
                   dtype=observation.dtype)
    # A hit row is degraded at intensity 1, the others at 0 (unchanged).
    hit = (u < pairs.row_parameter(R, "R")).to(observation.dtype)
    return _adversarial(layout, out, pairs, pairs.gather_row(hit), kappa_pos_m,
                        kappa_speed_mps, adversary, alpha_s)


def uniform_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter,
                        kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                        generator: torch.Generator | None = None,
                        active: torch.Tensor | None = None) -> torch.Tensor:
    """Benign degradation: ``xi - s`` uniform in the ``kappa`` box, so ``o - s`` is uniform in
    ``[-R kappa, R kappa]`` for the own position, each intruder's position, each speed and
    the distance to goal, all independent.

    Draws ``4 R + 3 Q`` uniforms from ``generator`` in one call (``R`` rows: own east, north,
    speed, goal; ``Q`` valid pairs: intruder east, north, speed). Other arguments as for
    :func:`adversarial_observation`.
    """
    out = spare_copy(observation)
    pairs = read_pairs(layout, out, active)
    rows, q = pairs.num_rows, pairs.row.shape[0]
    u = torch.rand(4 * rows + 3 * q, generator=generator, device=observation.device,
                   dtype=observation.dtype) * 2.0 - 1.0
    own, slot = u[: 4 * rows].reshape(rows, 4), u[4 * rows:].reshape(q, 3)
    row_rate, pair_rate = pairs.row_parameter(R, "R"), pairs.pair_parameter(R, "R")
    own_east = pairs.gather_row(own[:, 0] * (row_rate * kappa_pos_m))
    own_north = pairs.gather_row(own[:, 1] * (row_rate * kappa_pos_m))
    # r = p_i - p_j: the own error enters with +, the intruder's with -.
    dp = pair_rate * kappa_pos_m
    rx = pairs.r_east + own_east - slot[:, 0] * dp
    ry = pairs.r_north + own_north - slot[:, 1] * dp
    speed = pairs.speed + slot[:, 2] * (pair_rate * kappa_speed_mps)
    row_speed = pairs.row_speed + own[:, 2] * (row_rate * kappa_speed_mps)
    row_goal = pairs.row_goal + own[:, 3] * (row_rate * kappa_pos_m)
    return write_pairs(layout, out, pairs, rx, ry, speed, row_speed, row_goal, out=out)


def degrade_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter,
                        kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                        model: str = "deterministic", adversary: str = "hide_danger",
                        alpha_s: Parameter = 5.0, generator: torch.Generator | None = None,
                        active: torch.Tensor | None = None) -> torch.Tensor:
    """Dispatch to the degradation ``model`` (one of :data:`MODELS`).

    Arguments are those of the model functions; ``adversary`` and ``alpha_s`` are unused by
    ``"uniform"``, ``generator`` by ``"deterministic"``. Parameter values are validated by
    the callers that build filters (:mod:`uas_sep_env.filters.safety_filter`), names here.
    """
    if model == "deterministic":
        return adversarial_observation(layout, observation, R, kappa_pos_m, kappa_speed_mps,
                                       adversary, alpha_s, active)
    if model == "probabilistic":
        return contaminated_observation(layout, observation, R, kappa_pos_m, kappa_speed_mps,
                                        adversary, alpha_s, generator, active)
    if model == "uniform":
        return uniform_observation(layout, observation, R, kappa_pos_m, kappa_speed_mps,
                                   generator, active)
    raise ValueError(f"unknown model {model!r}; choose one of {MODELS}")


def _adversary(name: str) -> str:
    if name not in ADVERSARIES:
        raise ValueError(f"unknown adversary {name!r}; choose one of {ADVERSARIES}")
    return name


def degradation_margins(R_max: float, kappa_pos_m: float, kappa_speed_mps: float,
                        model: str) -> tuple[float, float]:
    """Bound widening ``(position_margin_m, speed_margin_mps)`` for
    :meth:`~uas_sep_env.layout.ObservationLayout.with_margins` so that the declared bounds
    hold for degraded observations: relative positions move up to ``2 R kappa_p``, the
    distance to goal ``R kappa_p`` (covered by the same margin) and speeds ``R kappa_v``;
    the probabilistic model can apply the full ``kappa`` whenever ``R > 0``.

    Args:
        R_max: The largest ``R`` of any batch row.
    """
    scale = (1.0 if R_max > 0 else 0.0) if model == "probabilistic" else R_max
    return 2.0 * scale * kappa_pos_m, scale * kappa_speed_mps

