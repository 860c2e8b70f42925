"""The analytic simulator: exact flights with known ground truth."""

from .flight import SimResult, simulate
from .scenario import Scenario, scenario_from_dict

__all__ = ["SimResult", "Scenario", "scenario_from_dict", "simulate"]
