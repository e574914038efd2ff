"""Runtime safety filters as stages (one file each); importing this package registers them."""

from .cbf import CBFSafetyFilter
from .certified import CertifiedSafetyFilter
from .observation import WorstCaseObservationFilter
from .predictive import PredictiveSafetyFilter, RightOfWayPredictiveFilter

__all__ = ["CBFSafetyFilter", "CertifiedSafetyFilter", "WorstCaseObservationFilter", "PredictiveSafetyFilter",
           "RightOfWayPredictiveFilter"]
