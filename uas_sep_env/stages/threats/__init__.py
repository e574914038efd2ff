"""GNSS threat models as stages (one file each); importing this package registers them."""

from .adversarial import AdversarialDegradation
from .contamination import ContaminationDegradation
from .uniform import UniformDegradation

__all__ = ["AdversarialDegradation", "ContaminationDegradation", "UniformDegradation"]
