"""Representation objectives, chosen by name with :func:`build_objective` (registry: OBJECTIVES)."""

from simsr.objectives.base import OBJECTIVES, Latents, build_objective, register_objective
from simsr.objectives.simsr import SimSR, SimSRBasic, simsr_distances, simsr_loss

__all__ = [
    "OBJECTIVES",
    "Latents",
    "SimSR",
    "SimSRBasic",
    "build_objective",
    "register_objective",
    "simsr_distances",
    "simsr_loss",
]
