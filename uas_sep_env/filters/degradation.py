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

from .barrier import barrier, heading_vector, relative_velocity
from .pairs import read_pairs, write_pairs
from .params import Parameter, per_aircraft, per_slot

__all__ = [
    "MODELS", "ADVERSARIES", "adversarial_observation", "contaminated_observation",
    "uniform_observation", "degrade_observation", "degradation_margins", "critical_slot",
]

MODELS: tuple[str, ...] = ("deterministic", "probabilistic", "uniform")
"""Names accepted by ``model``."""

ADVERSARIES: tuple[str, ...] = ("hide_danger", "show_danger")
"""Names accepted by ``adversary`` (used by the deterministic and probabilistic models)."""


def _sign_nonzero(x: torch.Tensor) -> torch.Tensor:
    return torch.where(x >= 0, 1.0, -1.0).to(x.dtype)


def critical_slot(h: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The most critical intruder of each row: lowest barrier among valid slots.

    Args:
        h: ``(..., N, K)`` barrier values; valid: ``(..., N, K)`` bool.

    Returns:
        ``(index (..., N) long, any_valid (..., N) bool)``; ties go to the lower (nearer)
        slot; ``index`` is 0 in rows without a valid slot.
    """
    masked = h.masked_fill(~valid, float("inf"))
    return masked.argmin(dim=-1), valid.any(dim=-1)


def _gather_slot(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[..., n, index[..., n], ...]`` for ``x`` shaped ``(..., N, K, *rest)``."""
    rest = x.shape[index.ndim + 1:]
    idx = index.reshape(*index.shape, 1, *([1] * len(rest))).expand(*index.shape, 1, *rest)
    return torch.gather(x, index.ndim, idx).squeeze(index.ndim)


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
    pairs = read_pairs(layout, observation, active)
    direction = 1.0 if adversary == "hide_danger" else -1.0
    r_aircraft = per_aircraft(R, observation, "R")
    dp = per_slot(r_aircraft * kappa_pos_m, 2)          # (..., 1, 1, 1) or number
    dv = r_aircraft * kappa_speed_mps                   # (..., 1) or number
    sign_r = _sign_nonzero(pairs.r) if direction > 0 else torch.sign(pairs.r)
    r_obs = pairs.r + (2.0 * direction) * dp * sign_r
    d_own = heading_vector(pairs.own_heading)           # (..., N, 2)
    d_int = heading_vector(pairs.heading)               # (..., N, K, 2)
    # Intruder speeds: maximise (hide) or minimise (show) r~ . v~_rel per slot.
    speed = pairs.speed - direction * per_slot(dv) * torch.sign((r_obs * d_int).sum(-1))
    # Own quantities against the most critical intruder by the true barrier.
    v_rel = relative_velocity(pairs.own_speed, pairs.own_heading, pairs.speed, pairs.heading)
    h_true = barrier(pairs.r, v_rel, per_slot(per_aircraft(alpha_s, observation, "alpha_s")))
    critical, seen = critical_slot(h_true, pairs.valid)
    r_obs_c = _gather_slot(r_obs, critical)             # (..., N, 2)
    own_speed = pairs.own_speed + direction * dv * torch.sign((r_obs_c * d_own).sum(-1))
    push = direction * _gather_slot(sign_r, critical)  # own displacement direction
    goal = pairs.distance_to_goal - r_aircraft * kappa_pos_m * torch.sign((push * d_own).sum(-1))
    own_speed = torch.where(seen, own_speed, pairs.own_speed)
    goal = torch.where(seen, goal, pairs.distance_to_goal)
    return write_pairs(layout, observation, pairs, r_obs, own_speed, speed, goal)


def contaminated_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter,
                             kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                             adversary: str = "hide_danger", alpha_s: Parameter = 5.0,
                             generator: torch.Generator | None = None,
                             active: torch.Tensor | None = None) -> torch.Tensor:
    """R-contamination: each row is, with probability ``R``, the fully adversarial row
    (:func:`adversarial_observation` at ``R = 1``), else the true row.

    One uniform draw per row, shape ``(..., N)``, from ``generator`` (on the observation's
    device). Arguments as for :func:`adversarial_observation`.
    """
    full = adversarial_observation(layout, observation, 1.0, kappa_pos_m, kappa_speed_mps,
                                   adversary, alpha_s, active)
    u = torch.rand(observation.shape[:-1], generator=generator, device=observation.device,
                   dtype=observation.dtype)
    hit = u < per_aircraft(R, observation, "R")
    return torch.where(hit.unsqueeze(-1), full, observation)


def uniform_observation(layout: ObservationLayout, observation: torch.Tensor, R: Parameter,
                        kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                        generator: torch.Generator | None = None,
                        active: torch.Tensor | None = None) -> torch.Tensor:
    """Benign degradation: ``xi - s`` uniform in the ``kappa`` box, so ``o - s`` is uniform in
    ``[-R kappa, R kappa]`` for the own position, each intruder's position, each speed and
    the distance to goal, all independent.

    Draws ``(..., N, 4 + 3 K)`` uniforms from ``generator`` in one call (own east, north,
    speed, goal; then east, north, speed per slot). Other arguments as for
    :func:`adversarial_observation`.
    """
    pairs = read_pairs(layout, observation, active)
    k = layout.num_intruders
    u = torch.rand((*observation.shape[:-1], 4 + 3 * k), generator=generator,
                   device=observation.device, dtype=observation.dtype) * 2.0 - 1.0
    r_aircraft = per_aircraft(R, observation, "R")
    dp = r_aircraft * kappa_pos_m
    dv = r_aircraft * kappa_speed_mps
    own_error = u[..., 0:2] * per_slot(dp)                        # (..., N, 2)
    slots = u[..., 4:].reshape(*observation.shape[:-1], k, 3)
    intruder_error = slots[..., 0:2] * per_slot(dp, 2)            # (..., N, K, 2)
    # r = p_i - p_j: own error enters with +, the intruder's with -.
    r_obs = pairs.r + own_error.unsqueeze(-2) - intruder_error
    speed = pairs.speed + slots[..., 2] * per_slot(dv)
    own_speed = pairs.own_speed + u[..., 2] * dv
    goal = pairs.distance_to_goal + u[..., 3] * dp
    return write_pairs(layout, observation, pairs, r_obs, own_speed, speed, goal)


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
                                       _adversary(adversary), alpha_s, active)
    if model == "probabilistic":
        return contaminated_observation(layout, observation, R, kappa_pos_m, kappa_speed_mps,
                                        _adversary(adversary), alpha_s, generator, active)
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

