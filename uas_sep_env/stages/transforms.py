"""TorchRL transforms: GNSS degradation and the two runtime safety filters.

Named :class:`~uas_sep_env.stages.torchrl.StageTransform` s over the stages of
:mod:`uas_sep_env.stages` (see that module for the keys they read and write)::

    >>> from torchrl.envs import Compose, TransformedEnv
    >>> from uas_sep_env import UASSepTorchEnv
    >>> from uas_sep_env.filters import CBFActionFilterTransform, GNSSDegradationTransform
    >>> env = TransformedEnv(UASSepTorchEnv(num_envs=2, seed=0), Compose(
    ...     GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=0.5)))
    >>> td = env.rollout(3)
    >>> td["next", "agents", "info", "cbf", "overridden"].shape
    torch.Size([2, 3, 65, 1])

* :class:`GNSSDegradationTransform` ``(R, *, model="adversarial", **params)`` degrades
  ``("agents", "observation")`` on reset and step and widens its spec bounds truthfully;
* :class:`ObservationFilterTransform` ``(R_max, **params)`` replaces it by ``o*``;
* :class:`CBFActionFilterTransform` ``(R_max, **params)`` filters ``("agents", "action")``
  against the observation *it* received; reports under ``("agents", "info", "cbf")``;
  :class:`PredictiveFilterTransform` / :class:`RightOfWayFilterTransform` likewise for the
  predictive filter (``"predictive"`` / ``"predictive_row"``);
  :func:`cbf_rates` computes the override and infeasibility rates of a rollout.

Every rate and weight may be a number or a ``(B,)`` tensor (one value per batch row).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from uas_sep_env.stages.registry import make_filter, make_threat
from uas_sep_env.stages.torchrl import StageTransform, rates

__all__ = ["GNSSDegradationTransform", "ObservationFilterTransform", "CBFActionFilterTransform",
           "PredictiveFilterTransform", "RightOfWayFilterTransform", "cbf_rates", "StageTransform"]

class GNSSDegradationTransform(StageTransform):
    """Degrade ``("agents", "observation")`` with the registered threat model ``model``.

    Args:
        R: Degradation intensity in [0, 1] (a number or a ``(B,)`` tensor, one per row).
        model: Threat-model name (:func:`uas_sep_env.stages.stage_names` ``("threat")``).
        **params: The model's keyword arguments, as for :class:`uas_sep_env.wrappers.GNSSDegradation`
            (e.g. ``bounds``: the GNSS bounds ``kappa`` in m and m/s).
    """

    def __init__(self, R: float | torch.Tensor, *, model: str = "adversarial", **params: Any) -> None:
        super().__init__(make_threat(model, R, **params))


class ObservationFilterTransform(StageTransform):
    """Replace ``("agents", "observation")`` by the worst case ``o*`` over ``U(o, R_max)``.

    Args:
        R_max: Assumed degradation bound in [0, 1] (number or ``(B,)`` tensor).
        **params: As for :class:`uas_sep_env.wrappers.ObservationFilter` (``alpha_s`` in s,
            ``solver``, ``bounds``).
    """

    def __init__(self, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(make_filter("observation", R_max, **params))


class CBFActionFilterTransform(StageTransform):
    """The DT-CBF action filter (Algorithm 1) on ``("agents", "action")``; reports under
    ``("agents", "info", "cbf")``.

    Args:
        R_max: Assumed degradation bound in [0, 1] (number or ``(B,)`` tensor).
        **params: As for :class:`uas_sep_env.wrappers.CBFActionFilter` (``alpha_s`` in s,
            ``gamma`` in (0, 1), ``solver``, ``bounds``).
    """

    def __init__(self, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(make_filter("action", R_max, **params))


class PredictiveFilterTransform(StageTransform):
    """The predictive action filter on ``("agents", "action")``; reports under
    ``("agents", "info", "predictive")``.

    Args:
        R_max: Assumed degradation bound in [0, 1] (number or ``(B,)`` tensor).
        **params: As for :class:`uas_sep_env.wrappers.PredictiveActionFilter` (``horizon_s``
            in s, ``separation_m`` in m, ``backup``, ``fallback``, ...).
    """

    def __init__(self, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(make_filter("predictive", R_max, **params))


class RightOfWayFilterTransform(StageTransform):
    """The right-of-way predictive action filter; reports under
    ``("agents", "info", "predictive_row")``.

    Args:
        R_max: Assumed degradation bound in [0, 1] (number or ``(B,)`` tensor).
        **params: As for :class:`uas_sep_env.wrappers.RightOfWayActionFilter`.
    """

    def __init__(self, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(make_filter("predictive_row", R_max, **params))


def cbf_rates(rollout: TensorDictBase, batch_dims: int = 0) -> dict[str, Any]:
    """Override and infeasibility rates of a rollout through :class:`CBFActionFilterTransform`
    (:func:`uas_sep_env.stages.torchrl.rates` with ``key="cbf"``)."""
    return rates(rollout, "cbf", batch_dims)
