"""``"uniform"``: benign, independent uniform errors within ``R kappa``."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.filters.degradation import degradation_margins, uniform_observation
from uas_sep_env.filters.fused import uniform_row_rates
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_threat import SensingThreat

from ..base import Margins, ObservationStage
from ..context import StageContext
from ..registry import register_stage
from ._common import PAPER_BOUNDS, GNSSBounds, cached_sensing_threat, intensity, parameter_max, stream

__all__ = ["UniformDegradation"]


@register_stage("uniform", example={"R": 0.5})
class UniformDegradation(ObservationStage):
    """``xi - s`` uniform in the ``kappa`` box, independently for every observer row, own
    quantity, intruder position and speed (see
    :func:`uas_sep_env.filters.degradation.uniform_observation`).

    Args:
        R: Intensity in [0, 1], number or per-row tensor.
        bounds: ``kappa``.
        layout: Observation layout.
        seed: Optional salt separating this stage's random stream from another's.
    """

    offers_pairs = True  # its sensing form records the pairs it wrote (the post-hoc kernel offers none)

    role = "threat"
    random = True

    def __init__(self, R: Any, *, bounds: GNSSBounds = PAPER_BOUNDS,
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R = intensity(R)
        self.bounds = GNSSBounds.coerce(bounds)
        self._record(R=self.R, bounds=self.bounds)

    def margins(self) -> Margins:
        return Margins(*degradation_margins(parameter_max(self.R), self.bounds))

    def transform(self, ctx: StageContext) -> torch.Tensor:
        key, step = stream(ctx, self.stream_salt)
        return uniform_observation(ctx.layout, ctx.observation, self.R, key=key, step=step,
                                   bounds=self.bounds, active=ctx.active, index=ctx.slot_index,
                                   in_place=ctx.owned)

    def sensing_threat(self, num_rows: int, dtype: torch.dtype) -> SensingThreat | None:
        def build() -> SensingThreat:
            rates = uniform_row_rates(self.R, self.bounds.kappa_pos_m, self.bounds.kappa_speed_mps, num_rows, dtype)
            return SensingThreat("uniform", rates, True, self, salt=self.stream_salt)

        return cached_sensing_threat(self, (self.R,), (self.bounds, self.stream_salt), num_rows, dtype, build)
