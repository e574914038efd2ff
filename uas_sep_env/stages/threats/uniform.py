"""``"uniform"``: benign, independent uniform errors within ``R kappa``."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.filters.degradation import degradation_margins, uniform_observation
from uas_sep_env.layout import ObservationLayout

from ..base import Margins, ObservationStage
from ..context import StageContext
from ..registry import register_stage
from ._common import PAPER_BOUNDS, GNSSBounds, intensity, parameter_max, stream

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
