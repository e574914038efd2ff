"""PPO training of the shared attention policy with TorchRL (``uas-sep train``)."""

from __future__ import annotations

from uas_sep_env.training.ppo import TrainConfig, TrainResult, plot_training_curve, train
from uas_sep_env.training.shaping import MixedScenarios

__all__ = [
    "MixedScenarios",
    "TrainConfig",
    "TrainResult",
    "plot_training_curve",
    "train",
]
