"""uas-sep-env: batched airspace environments and runtime safety filters for learned
small-UAS separation policies under GNSS degradation.

``import uas_sep_env`` registers ``UASSep-v0`` with Gymnasium::

    import gymnasium, uas_sep_env
    env = gymnasium.make("UASSep-v0")
"""

from __future__ import annotations

from uas_sep_env.adapters.registration import register_envs
from uas_sep_env.config import SensingConfig
from uas_sep_env.constants import PACKAGE_VERSION
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.reward import SeparationReward
from uas_sep_env.scenario import Route, Scenario, default_scenario, load_scenario
from uas_sep_env.simulator.core import BatchedAirspace, StepResult

__version__ = PACKAGE_VERSION

__all__ = [
    "BatchedAirspace", "ObservationLayout", "Route", "Scenario", "SensingConfig",
    "SeparationReward", "StepResult", "default_scenario", "load_scenario", "UASSepEnv",
    "UASSepTorchEnv", "__version__",
]

register_envs()


def __getattr__(name: str):  # lazy: importing the package must not import torchrl
    if name == "UASSepEnv":
        from uas_sep_env.adapters.envs.gym_env import UASSepEnv

        return UASSepEnv
    if name == "UASSepTorchEnv":
        from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv

        return UASSepTorchEnv
    raise AttributeError(f"module 'uas_sep_env' has no attribute {name!r}")
