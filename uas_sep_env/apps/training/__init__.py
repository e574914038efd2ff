"""PPO training of the shared attention policy with TorchRL (``uas-sep train``)."""

from __future__ import annotations

from uas_sep_env.apps.training.config import TrainConfig
from uas_sep_env.apps.training.lagrangian import LagrangeMultiplier
from uas_sep_env.apps.training.ppo import TrainResult, plot_training_curve, train
from uas_sep_env.apps.training.run_files import OutDirNotEmptyError
from uas_sep_env.apps.training.schedule import DegradationSchedule
from uas_sep_env.apps.training.selection import selection_score
from uas_sep_env.apps.training.shaping import MixedScenarios

__all__ = [
    "DegradationSchedule",
    "LagrangeMultiplier",
    "MixedScenarios",
    "OutDirNotEmptyError",
    "TrainConfig",
    "TrainResult",
    "plot_training_curve",
    "selection_score",
    "train",
]
