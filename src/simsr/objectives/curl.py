"""CURL (Laskin, Srinivas and Abbeel, ICML 2020): contrastive learning of the encoder.

For a batch of B observations, two independent random crops of each (the agent's
``crop_size``; see ``simsr.nn.augment``): the anchor is encoded by the online encoder (the
query q, with gradient), the positive by the momentum encoder (the key k, no gradient). With a
learned bilinear similarity sim(q, k) = q^T W k, the loss is InfoNCE with the other keys of the
batch as negatives:

    logits_ij = q_i^T W k_j - max_j' q_i^T W k_j'       (the shift does not change the loss)
    loss      = cross_entropy(logits, labels = i)       = -mean_i log softmax_j(logits_i)_i

W is this objective's parameter (its Adam); the query's gradient trains the encoder.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from hydra.core.config_store import ConfigStore
from torch import Tensor, nn

from simsr.config import ObjectiveConfig, rule
from simsr.objectives.base import Latents


class CURL(nn.Module):
    """InfoNCE between online latents of anchors and momentum latents of positives."""

    required_latents = ("z", "z_hat_positive")

    def __init__(self, latent_dim: int, action_dim: int, gamma: float, curl_weight: float):
        super().__init__()
        self.W = nn.Parameter(torch.rand(latent_dim, latent_dim))  # CURL's initialisation: U[0, 1)
        self.curl_weight = float(curl_weight)

    def forward(self, latents: Latents, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        query, key = latents.require(*self.required_latents)
        with torch.autocast(device_type=query.device.type, enabled=False):
            logits = query.float() @ self.W @ key.detach().float().T
            logits = logits - logits.max(dim=1, keepdim=True).values.detach()
            labels = torch.arange(logits.shape[0], device=logits.device)
            loss = F.cross_entropy(logits, labels)
        accuracy = (logits.argmax(dim=1) == labels).float().mean()
        return self.curl_weight * loss, {"curl_loss": loss.detach(), "curl_accuracy": accuracy.detach()}


@dataclass
class CURLConfig(ObjectiveConfig):
    curl_weight: float = rule(ge=0.0)


ConfigStore.instance().store(group="schema/objective", name="curl", node=CURLConfig)
