"""``"adversarial"``: the paper's danger-hiding adversary (deterministic GNSS degradation)."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.filters.degradation import adversarial_observation, check_adversary, degradation_margins
from uas_sep_env.filters.fused import adversarial_row_rates, per_row
from uas_sep_env.filters.params import check_parameter
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_threat import SensingThreat

from ..base import Margins, ObservationStage
from ..context import StageContext
from ..registry import register_stage
from ._common import PAPER_BOUNDS, GNSSBounds, cached_sensing_threat, intensity, parameter_max

__all__ = ["AdversarialDegradation"]


@register_stage("adversarial", example={"R": 0.5}, aliases=("deterministic",))
class AdversarialDegradation(ObservationStage):
    """``o = (1 - R) s + R xi`` with the adversary's ``xi``: every observer's view of every
    intruder is displaced ``R kappa_p`` per axis away and speeds are pushed ``R kappa_v`` so
    the pair looks diverging (``adversary="hide_danger"``, the paper's), or the reverse
    (``"show_danger"``); see :func:`uas_sep_env.filters.degradation.adversarial_observation`.

    Args:
        R: Intensity in [0, 1], a number or a per-row ``(B,)`` tensor.
        bounds: ``kappa`` (default the paper's 60 m, 2 m/s).
        adversary: ``"hide_danger"`` or ``"show_danger"``.
        alpha_s: Barrier weight (s) with which the adversary ranks intruders (> 0).
        layout: Observation layout (adapters set it from the env).
        seed: Unused (deterministic); accepted for a uniform stage interface.
    """

    role = "threat"
    offers_pairs = True

    def __init__(self, R: Any, *, bounds: GNSSBounds = PAPER_BOUNDS, adversary: str = "hide_danger",
                 alpha_s: Any = 5.0, layout: ObservationLayout | None = None,
                 seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R = intensity(R)
        self.bounds = GNSSBounds.coerce(bounds)
        self.adversary = check_adversary(adversary)
        self.alpha_s = check_parameter(alpha_s, "alpha_s", "positive")
        self._record(R=self.R, bounds=self.bounds, adversary=self.adversary, alpha_s=self.alpha_s)

    def margins(self) -> Margins:
        return Margins(*degradation_margins(parameter_max(self.R), self.bounds))

    def transform(self, ctx: StageContext) -> torch.Tensor:
        return adversarial_observation(ctx.layout, ctx.observation, self.R, bounds=self.bounds,
                                       adversary=self.adversary, alpha_s=self.alpha_s,
                                       active=ctx.active, index=ctx.slot_index, in_place=ctx.owned)

    def sensing_threat(self, num_rows: int, dtype: torch.dtype) -> SensingThreat | None:
        hide = self.adversary == "hide_danger"

        def build() -> SensingThreat:
            rates = adversarial_row_rates(self.R, self.bounds.kappa_pos_m, self.bounds.kappa_speed_mps, hide,
                                          num_rows, dtype)
            return SensingThreat("adversarial", rates, hide, self, alpha=per_row(self.alpha_s, "alpha_s", num_rows,
                                                                                   dtype))

        return cached_sensing_threat(self, (self.R, self.alpha_s), (self.bounds, self.adversary), num_rows, dtype,
                                     build)
