"""GNSS threat models as stages (one file each); importing this package registers them."""

from .adversarial import AdversarialDegradation
from .contamination import ContaminationDegradation
from .dropout import Dropout
from .gauss_markov import GaussMarkovBias
from .heading import HeadingError
from .policy_gradient import PolicyGradientAttack, ProbeLogits
from .spoofing import Spoofing
from .uniform import UniformDegradation

__all__ = ["AdversarialDegradation", "ContaminationDegradation", "UniformDegradation", "GaussMarkovBias", "Dropout",
           "Spoofing", "HeadingError",
           "PolicyGradientAttack", "ProbeLogits"]
