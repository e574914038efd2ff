"""``"contamination"``: R-contamination, the robust-training model (each row fully
adversarial with probability R)."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.filters.degradation import check_adversary, contaminated_observation, degradation_margins
from uas_sep_env.filters.fused import per_row
from uas_sep_env.filters.params import check_parameter
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_threat import SensingThreat

from ..base import Margins, ObservationStage
from ..context import StageContext
from ..registry import register_stage
from ._common import PAPER_BOUNDS, GNSSBounds, cached_sensing_threat, intensity, parameter_max, stream

__all__ = ["ContaminationDegradation"]


@register_stage("contamination", example={"R": 0.5}, aliases=("probabilistic",))
class ContaminationDegradation(ObservationStage):
    """Each aircraft's observation row is, independently each step with probability ``R``,
    the fully adversarial row (:class:`~.adversarial.AdversarialDegradation` at ``R = 1``),
    else the truth (Zongo et al.'s R-contamination; see
    :func:`uas_sep_env.filters.degradation.contaminated_observation`). Draws come from the
    env's per-episode keys (reproducible per row whatever the batching).

    Args:
        R: Contamination probability in [0, 1], number or per-row tensor.
        bounds, adversary, alpha_s, layout: As for the adversarial model.
        seed: Optional salt separating this stage's random stream from another's.
    """

    role = "threat"
    offers_pairs = True
    random = True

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
        return Margins(*degradation_margins(parameter_max(self.R), self.bounds, full_when_positive=True))

    def transform(self, ctx: StageContext) -> torch.Tensor:
        key, step = stream(ctx, self.stream_salt)
        return contaminated_observation(ctx.layout, ctx.observation, self.R, key=key, step=step,
                                        bounds=self.bounds, adversary=self.adversary,
                                        alpha_s=self.alpha_s, active=ctx.active, index=ctx.slot_index,
                                        in_place=ctx.owned)

    def sensing_threat(self, num_rows: int, dtype: torch.dtype) -> SensingThreat | None:
        def build() -> SensingThreat:
            return SensingThreat("contamination", per_row(self.R, "R", num_rows, dtype)[None, :],
                                 self.adversary == "hide_danger", self,
                                 alpha=per_row(self.alpha_s, "alpha_s", num_rows, dtype), salt=self.stream_salt,
                                 kappa=(self.bounds.kappa_pos_m, self.bounds.kappa_speed_mps))

        return cached_sensing_threat(self, (self.R, self.alpha_s), (self.bounds, self.adversary, self.stream_salt),
                                     num_rows, dtype, build)
