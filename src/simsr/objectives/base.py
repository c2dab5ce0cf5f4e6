"""What every representation objective shares: the latents it reads and the registry.

An objective is an ``nn.Module`` (it may own parameters, e.g. SimSR's dynamics ensemble; the
agent gives ``objective.parameters()`` their own optimiser) called as::

    loss, metrics = objective(latents, batch)

``latents`` are encoded once per update by the agent and reused by every loss; ``batch`` is
the replay batch, a dict with at least ``"action"`` (B, A), ``"reward"`` (B, 1) and
``"discount"`` (B, 1) tensors; ``metrics`` maps names to detached scalar tensors for logging.
An objective lists the latents it reads in its ``required_latents`` class attribute, so that an
agent may skip encoder passes nobody needs (fields it skips stay None).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass

from torch import Tensor, nn

from simsr.errors import ConfigError


@dataclass
class Latents:
    """The four encodings of one update (all (B, D))."""

    z: Tensor  # online encoder latent of obs, WITH grad
    z_next: Tensor | None = None  # online encoder latent of next_obs, no grad
    z_hat: Tensor | None = None  # momentum encoder latent of obs, no grad
    z_hat_next: Tensor | None = None  # momentum encoder latent of next_obs, no grad

    def require(self, *names: str) -> tuple[Tensor, ...]:
        """The named fields, or a clear error naming the first one that is None."""
        out = []
        for name in names:
            value = getattr(self, name)
            if value is None:
                raise ValueError(f"this objective needs latents.{name}, which the agent left as None")
            out.append(value)
        return tuple(out)


OBJECTIVES: dict[str, type[nn.Module]] = {}


def register_objective(name: str) -> Callable[[type[nn.Module]], type[nn.Module]]:
    """Class decorator: make an objective buildable as ``build_objective(name, ...)``."""

    def add(cls: type[nn.Module]) -> type[nn.Module]:
        if name in OBJECTIVES and OBJECTIVES[name] is not cls:
            raise ValueError(f"objective {name!r} is registered twice")
        OBJECTIVES[name] = cls
        return cls

    return add


def build_objective(name: str, latent_dim: int, action_dim: int, gamma: float, **kwargs) -> nn.Module:
    """Construct the registered objective ``name``; bad names or options -> one-line ConfigError."""
    if name not in OBJECTIVES:
        raise ConfigError(f"unknown objective {name!r}; valid: {', '.join(sorted(OBJECTIVES))}")
    cls = OBJECTIVES[name]
    params = inspect.signature(cls).parameters
    accepted = [p for p in params if p not in ("self", "latent_dim", "action_dim", "gamma")]
    unknown = sorted(k for k in kwargs if k not in accepted)
    if unknown:
        raise ConfigError(
            f"objective {name!r} has no option(s) {', '.join(unknown)}; valid: {', '.join(accepted)}"
        )
    return cls(latent_dim=latent_dim, action_dim=action_dim, gamma=gamma, **kwargs)
