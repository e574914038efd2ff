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

from tensordict import TensorDictBase

from uas_sep_env.stages.named import filter_adapter, threat_adapter
from uas_sep_env.stages.torchrl import StageTransform, rates

__all__ = ["GNSSDegradationTransform", "ObservationFilterTransform", "CBFActionFilterTransform",
           "PredictiveFilterTransform", "RightOfWayFilterTransform", "cbf_rates", "StageTransform"]

GNSSDegradationTransform = threat_adapter(
    StageTransform, "GNSSDegradationTransform", __name__, False,
    "Degrade ``('agents', 'observation')`` with the threat model ``model`` (arguments of "
    ":class:`uas_sep_env.wrappers.GNSSDegradation` without the env).")
ObservationFilterTransform = filter_adapter(
    StageTransform, "observation", "ObservationFilterTransform", __name__, False,
    "Replace ``('agents', 'observation')`` by ``o*`` (arguments of "
    ":class:`uas_sep_env.wrappers.ObservationFilter` without the env).")
CBFActionFilterTransform = filter_adapter(
    StageTransform, "action", "CBFActionFilterTransform", __name__, False,
    "DT-CBF action filter on ``('agents', 'action')`` (arguments of "
    ":class:`uas_sep_env.wrappers.CBFActionFilter` without the env).")


PredictiveFilterTransform = filter_adapter(
    StageTransform, "predictive", "PredictiveFilterTransform", __name__, False,
    "Predictive action filter on ``('agents', 'action')`` (arguments of "
    ":class:`uas_sep_env.wrappers.PredictiveActionFilter` without the env); reports under "
    "``('agents', 'info', 'predictive')``.")
RightOfWayFilterTransform = filter_adapter(
    StageTransform, "predictive_row", "RightOfWayFilterTransform", __name__, False,
    "Right-of-way predictive action filter (arguments of "
    ":class:`uas_sep_env.wrappers.RightOfWayActionFilter` without the env); reports under "
    "``('agents', 'info', 'predictive_row')``.")


def cbf_rates(rollout: TensorDictBase, batch_dims: int = 0) -> dict[str, Any]:
    """Override and infeasibility rates of a rollout through :class:`CBFActionFilterTransform`
    (:func:`uas_sep_env.stages.torchrl.rates` with ``key="cbf"``)."""
    return rates(rollout, "cbf", batch_dims)
