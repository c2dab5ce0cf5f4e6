"""Plain-PyTorch networks: encoder trunks and heads, latent dynamics ensemble, SAC actor/critic."""

from simsr.nn.dynamics import DynamicsEnsemble, gaussian_nll
from simsr.nn.encoder import ConvTrunk, Projection, StateTrunk, make_trunk
from simsr.nn.sac import Actor, Critic
from simsr.nn.utils import soft_update, weight_init

__all__ = [
    "Actor",
    "ConvTrunk",
    "Critic",
    "DynamicsEnsemble",
    "Projection",
    "StateTrunk",
    "gaussian_nll",
    "make_trunk",
    "soft_update",
    "weight_init",
]
