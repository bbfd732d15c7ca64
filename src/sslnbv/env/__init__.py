"""One reconstruction cycle, its factory and a Gymnasium wrapper."""

from sslnbv.env.cycle import CycleState, Observation, ReconstructionCycle
from sslnbv.env.factory import CycleFactory

__all__ = ["CycleFactory", "CycleState", "Observation", "ReconstructionCycle"]
