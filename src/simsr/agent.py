"""The SimSR + SAC agent: a LightningModule with manual optimisation.

`training_step` is Algorithm 1 of the paper (one update); every line is one call deep.
The networks and losses below it are plain PyTorch (`simsr.nn`, `simsr.objectives`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import DictConfig, OmegaConf

from simsr import checkpoint
from simsr.config import AgentConfig, Augment, Config, Precision
from simsr.data.replay_buffer import with_stacks
from simsr.errors import CheckpointError, one_line
from simsr.nn.augment import center_crop, random_crop, random_shift
from simsr.nn.encoder import Projection, make_trunk
from simsr.nn.sac import Actor, Critic
from simsr.nn.utils import soft_update
from simsr.objectives import Latents, make_objective
from simsr.updates import ValueAndRepresentation, make_optimizers, make_strategy, step

SHIFT_PAD = 4  # DrQ's random shift: +-4 pixels at 84x84


class SimSRAgent(L.LightningModule):
    """Encoder, momentum encoder, representation objective (with its dynamics ensemble),
    tanh-Gaussian actor, twin critic and target critic, and the SAC temperature.

    The online encoder is `trunk` (convs) + `projection` (linear, then the head: L2 for SimSR;
    LayerNorm etc. for the baselines): the critic's and the representation objective's. The actor
    reads the trunk's features detached and has its own projection (official code). The momentum
    encoder (EMA of the online encoder) serves both the SimSR targets and the target critic.
    """

    def __init__(self, obs_shape: tuple[int, ...], action_dim: int, cfg: AgentConfig | DictConfig):
        super().__init__()
        self.automatic_optimization = False
        if isinstance(cfg, DictConfig):  # the ``agent`` node of a composed config
            cfg = OmegaConf.to_object(cfg)
        self.cfg = cfg
        enc = cfg.encoder

        if cfg.crop_size is not None:  # CURL's random crop: the trunk sees crop_size x crop_size
            obs_shape = (obs_shape[0], cfg.crop_size, cfg.crop_size)
        self.trunk = make_trunk(
            obs_shape, enc.num_layers, enc.num_filters, enc.state_hidden_dim, enc.identity
        )
        head = (enc.projection_hidden_dim, enc.normalize, enc.layer_norm, enc.tanh, enc.identity)
        # the identity encoder's latent is the state itself: cfg.latent_dim does not apply
        latent_dim = self.trunk.repr_dim if enc.identity else cfg.latent_dim
        self.projection = Projection(self.trunk.repr_dim, latent_dim, *head)
        self.momentum_trunk = _frozen_copy(self.trunk)
        self.momentum_projection = _frozen_copy(self.projection)
        if cfg.freeze_encoder:
            self.trunk.requires_grad_(False)
            self.projection.requires_grad_(False)

        self.actor = Actor(
            self.trunk.repr_dim,
            action_dim,
            latent_dim,
            cfg.hidden_dim,
            cfg.actor.log_std_min,
            cfg.actor.log_std_max,
            *head,
        )
        self.critic = Critic(latent_dim, action_dim, cfg.hidden_dim)
        self.critic_target = _frozen_copy(self.critic)

        self.objective = make_objective(cfg.objective, latent_dim, action_dim, cfg.discount)

        self.log_alpha = torch.nn.Parameter(torch.tensor(math.log(cfg.init_temperature)))
        self.target_entropy = -float(action_dim)
        self.register_buffer("num_updates", torch.zeros((), dtype=torch.long))  # what checkpoints hold
        # num_updates on the host, read from the buffer once per fit (on_train_start): the
        # update's schedule (actor, targets) is decided without waiting for the device
        self.update_count = 0
        self.last_actor_metrics: dict[str, torch.Tensor] = {}  # logged between actor updates too
        self.update_strategy = make_strategy(cfg.encoder_update)
        self._resumed_optimizers: dict | list | None = None  # a checkpoint's, until configure_optimizers
        self._resumed_rng: dict | None = None  # a checkpoint's, until on_train_start

        # Speed switches (README "Performance"); they change how fast, not what, an update computes.
        # channels_last and compile concern the conv trunks: a states agent ignores them.
        pixels = len(obs_shape) == 3
        # bf16 conv passes: all of them, or only those without gradient (bf16_nograd)
        self.bf16 = cfg.precision in (Precision.bf16, Precision.bf16_nograd) and pixels
        self.bf16_with_grad = cfg.precision == Precision.bf16
        self.channels_last = bool(cfg.channels_last) and pixels
        if self.channels_last:
            self.trunk.to(memory_format=torch.channels_last)
            self.momentum_trunk.to(memory_format=torch.channels_last)
        if cfg.compile and pixels:
            self._compile_hot_modules()

    # ------------------------------------------------------------------ optimisers

    def configure_optimizers(self):
        """One Adam per role (``simsr.updates.ROLES``), holding the parameters the update
        strategy gives that role; a resumed run's optimiser states applied (``resume``)."""
        groups = self.update_strategy.parameter_groups(self)
        self.optimizer_roles = list(groups)
        self.role_optimizers = make_optimizers(groups, self.cfg.optim)
        if self._resumed_optimizers is not None:
            self.load_optimizer_states(self._resumed_optimizers)
            self._resumed_optimizers = None
        return list(self.role_optimizers.values())

    def load_weights(self, state: dict, source: Path) -> None:
        """A checkpoint's agent state (``source``: its file, for the error line)."""
        try:
            self.load_state_dict(state)
        except RuntimeError as exc:  # missing, unexpected or misshapen tensors
            raise CheckpointError(
                f"{source}: its agent state does not fit this agent: {one_line(exc)[:300]}"
            ) from None

    def optimizer_states(self) -> dict[str, dict]:
        """Every optimiser's state, keyed by its role: what a checkpoint saves."""
        return {role: opt.state_dict() for role, opt in self.role_optimizers.items()}

    def load_optimizer_states(self, states: dict[str, dict] | list[dict]) -> None:
        """Optimiser states of a checkpoint (``optimizer_states``; or a list in role order, as
        checkpoints written before role keys hold them), into the optimisers."""
        for role, state in checkpoint.optimizer_states_by_role(states, self.optimizer_roles).items():
            try:
                self.role_optimizers[role].load_state_dict(state)
            except ValueError as exc:  # parameter groups of other sizes
                raise CheckpointError(
                    f"the {role} optimiser's saved state does not fit: {one_line(exc)}"
                ) from None

    def resume(self, optimizers: dict[str, dict] | list[dict], rng: dict) -> None:
        """Continue a checkpoint's run: its optimiser states, applied when Lightning creates the
        optimisers, and its RNG states, applied at train start."""
        self._resumed_optimizers, self._resumed_rng = optimizers, rng

    def on_train_start(self) -> None:
        self.update_count = int(self.num_updates)  # a checkpoint's, once loaded
        # After every callback's on_train_start (Lightning calls the module's hook last), so
        # that nothing draws from the restored RNGs before the first collected step.
        if self._resumed_rng is not None:
            checkpoint.load_rng_state(self._resumed_rng, self.device)
            self._resumed_rng = None

    def optimizers_by_role(self) -> dict:
        """The optimisers Lightning steps (its wrappers of ``configure_optimizers``'), by role."""
        return dict(zip(self.optimizer_roles, self.optimizers(), strict=True))

    # ------------------------------------------------------------------ the update

    def training_step(self, dataloader_iter):
        """One update of Algorithm 1 (SimSR + SAC), after the collector has recorded a step
        (the first step of a run with ``agent.seed_end_updates``: that many updates).

        The batch is drawn here, not prefetched by Lightning, so that it is sampled after the
        latest transition was added (as in Algorithm 1) and a resumed run samples exactly what
        the uninterrupted one would. How the value loss and the representation loss step the
        shared encoder is the update strategy's (``agent.encoder_update``, ``simsr.updates``).
        See docs/objectives.md.
        """
        optimizers = self.optimizers_by_role()
        if self.update_count == 0 and self.cfg.seed_end_updates > 0:
            # SAC-AE's burst when the seed steps end (agent.seed_end_updates): its schedule is
            # keyed to the environment step, which stands still through the burst, so every
            # update of it also trains the actor and temperature and moves the targets
            for _ in range(self.cfg.seed_end_updates - 1):
                self.update(dataloader_iter, optimizers, every_schedule=True)
            return self.update(dataloader_iter, optimizers, every_schedule=True)
        return self.update(dataloader_iter, optimizers)

    def update(self, dataloader_iter, optimizers: dict, every_schedule: bool = False) -> dict:
        """One update: critic and representation, then the actor and temperature and the
        targets on their schedules (every ``update_every`` updates; each one if
        ``every_schedule``); -> the metrics of the update."""
        update = self.update_count

        batch = self.sample_batch(dataloader_iter)  # B_i ~ D
        # train value function (SAC) and encoder + dynamics (Eqs. batchwise_mse_loss, dynamics_loss)
        value = self.update_strategy.step(self, batch, optimizers, self.manual_backward)

        if every_schedule or update % self.cfg.actor.update_every == 0:  # train policy and temperature (SAC)
            actor_loss, alpha_loss, actor_metrics = self.actor_loss(*self.actor_inputs(batch, value))
            step([optimizers["actor"], optimizers["alpha"]], actor_loss + alpha_loss, self.manual_backward)
            self.last_actor_metrics = actor_metrics

        if every_schedule or update % self.cfg.critic.target_update_every == 0:
            self.update_targets()

        self.num_updates += 1
        self.update_count += 1
        return {
            **value.metrics,
            **self.last_actor_metrics,
            "critic_loss": value.critic_loss.detach(),
            "alpha": self.alpha.detach(),
        }

    def actor_inputs(self, batch, value: ValueAndRepresentation) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor's input and its Q's latent: the features the update's steps were taken at,
        or, where the strategy leaves them out (``sequential``), obs encoded anew by the encoder
        those steps left, only on the updates that train the actor."""
        if value.shared_features is not None:
            return value.shared_features, value.shared_z
        with torch.no_grad():
            features = self.trunk_features(batch["obs"])
            return features, self.projection(features)

    def sample_batch(self, dataloader_iter) -> dict[str, torch.Tensor]:
        """The next batch on the device, augmented as configured. The replay's batch holds each
        frame once (``ReplayDataset``): that block crosses as one copy (asynchronous from the
        pinned memory of a CUDA run's loader), and obs and next_obs are made on the device as
        views of it; a batch that has them already (tests, tools) is taken as it is."""
        batch, _, _ = next(dataloader_iter)
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        if "frames" in batch:
            batch = with_stacks(batch)
        if self.cfg.crop_size is not None:  # CURL: independent random crops, on the device
            obs = batch["obs"]
            batch["obs"] = random_crop(obs, self.cfg.crop_size)
            batch["next_obs"] = random_crop(batch["next_obs"], self.cfg.crop_size)
            if "z_hat_positive" in self.objective.required_latents:  # the contrastive positive
                batch["obs_positive"] = random_crop(obs, self.cfg.crop_size)
        if self.cfg.augment == Augment.shift:  # DrQ: beyond the paper, which augments nothing
            batch["obs"] = random_shift(batch["obs"], SHIFT_PAD)
            batch["next_obs"] = random_shift(batch["next_obs"], SHIFT_PAD)
        return batch

    @torch.no_grad()
    def momentum_latents(self, batch, with_obs: bool | None = None) -> tuple[torch.Tensor | None, ...]:
        """The momentum encoder's latents (z_hat, z_hat_next, z_hat_positive) in one pass: of
        next_obs (the target critic's input) always, of obs only when the objective reads
        z_hat (or ``with_obs``), and of the contrastive positive crop when there is one; the
        latents not computed are None."""
        if with_obs is None:
            with_obs = "z_hat" in self.objective.required_latents
        keys = [k for k in ("obs", "next_obs", "obs_positive") if k in batch and (with_obs or k != "obs")]
        with self.autocast():
            momentum_features = self.momentum_trunk(self._as_input(torch.cat([batch[k] for k in keys])))
        latents = dict(zip(keys, self.momentum_projection(momentum_features.float()).chunk(len(keys))))
        return latents.get("obs"), latents["next_obs"], latents.get("obs_positive")

    def encode(
        self, batch, z_hat: torch.Tensor, z_hat_next: torch.Tensor, z_hat_positive: torch.Tensor | None = None
    ):
        """The online encoder's pass over the batch: trunk features of obs (with grad) and of
        next_obs (no grad), and the latents of the update (`Latents`), the momentum ones given."""
        obs, next_obs = self._as_input(batch["obs"]), self._as_input(batch["next_obs"])
        with self.autocast():
            features = self.trunk(obs)
        with torch.no_grad(), self.autocast():
            next_features = self.trunk(next_obs)
        features, next_features = features.float(), next_features.float()
        z = self.projection(features)
        with torch.no_grad():
            z_next = self.projection(next_features)
        return features, next_features, Latents(z, z_next, z_hat, z_hat_next, z_hat_positive)

    def trunk_features(self, obs: torch.Tensor) -> torch.Tensor:
        """The online trunk's features of a batch of observations, in fp32."""
        with self.autocast():
            return self.trunk(self._as_input(obs)).float()

    def critic_loss(self, latents: Latents, next_features: torch.Tensor, batch) -> torch.Tensor:
        """Soft Bellman residual of both Q heads against the target critic (SAC)."""
        with torch.no_grad():
            next_action, next_log_prob, _ = self.actor(next_features, sample=True)
            target_q1, target_q2 = self.critic_target(latents.z_hat_next, next_action)
            target_v = torch.min(target_q1, target_q2) - self.alpha.detach() * next_log_prob
            target_q = batch["reward"] + batch["discount"] * self.cfg.discount * target_v
        q1, q2 = self.critic(latents.z, batch["action"])
        return F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)

    def actor_loss(self, features: torch.Tensor, z: torch.Tensor):
        """SAC policy loss on detached features (the actor's input) and latent z (the critic's),
        and the temperature loss towards -|A| entropy."""
        action, log_prob, _ = self.actor(features.detach(), sample=True)
        q1, q2 = self.critic(z.detach(), action)
        actor_loss = (self.alpha.detach() * log_prob - torch.min(q1, q2)).mean()
        alpha_loss = (self.alpha * (-log_prob - self.target_entropy).detach()).mean()
        metrics = {
            "actor_loss": actor_loss.detach(),
            "alpha_loss": alpha_loss.detach(),
            "entropy": -log_prob.detach().mean(),
        }
        return actor_loss, alpha_loss, metrics

    def update_targets(self):
        """EMA targets: Q heads with tau 0.01, the momentum encoder with tau 0.05 (paper table)."""
        soft_update(self.critic_target, self.critic, self.cfg.critic.target_tau)
        if not self.cfg.freeze_encoder:  # an EMA of equal weights would still move them by rounding
            soft_update(self.momentum_trunk, self.trunk, self.cfg.critic.encoder_tau)
            soft_update(self.momentum_projection, self.projection, self.cfg.critic.encoder_tau)

    # ------------------------------------------------------------------ acting

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    @torch.no_grad()
    def act(self, obs: np.ndarray, sample: bool) -> np.ndarray:
        """One action for one observation: sampled while collecting, tanh(mean) in evaluation."""
        obs = torch.as_tensor(obs, device=self.device).unsqueeze(0)
        if self.cfg.crop_size is not None:  # CURL acts and is evaluated on the centre crop
            obs = center_crop(obs, self.cfg.crop_size)
        features = self.trunk_features(obs)
        action, _, mean_action = self.actor(features, sample=sample)
        chosen = action if sample else mean_action
        return chosen[0].float().numpy(force=True)  # to the host: the one read of an env step

    def _compile_hot_modules(self) -> None:
        """torch.compile the conv trunks in place (``Module.compile``: parameter names and
        state_dict keys stay as they are). Inductor fuses uint8 -> float, the /255, the casts
        to bf16 and the ReLUs around the convs, which run as eager oneDNN kernels. Static
        shapes (``dynamic=False``): a few graphs, one per (batch size, grad mode): the update's
        B with grad, B and 2B (3B with CURL's positive crop) without, and 1 for acting.
        Start-up: see README "Performance"."""
        if self.update_strategy.retains_graph:
            # the per-loss backward passes share one graph (retain_graph=True), which a compiled
            # backward that donates its buffers refuses (the error message names this switch)
            torch._functorch.config.donated_buffer = False
        for module in (self.trunk, self.momentum_trunk):
            module.compile(dynamic=False)

    def autocast(self):
        """bf16 autocast for the conv trunks only (``precision: bf16``; with ``bf16_nograd``
        only for passes entered without gradient): the callers convert the trunk's features to
        fp32 before the projection, so the L2 normalisation, the cosine matrices, every loss
        and the log-probabilities are computed in fp32."""
        if self.bf16 and (self.bf16_with_grad or not torch.is_grad_enabled()):
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return nullcontext()  # a states agent's MLP trunk stays fp32

    def _as_input(self, obs: torch.Tensor) -> torch.Tensor:
        """Pixels as the trunk wants them: NHWC-strided under ``channels_last`` (the layout
        oneDNN and tensor cores run natively; values and the flatten order are unchanged)."""
        if self.channels_last and obs.dim() == 4:
            return obs.contiguous(memory_format=torch.channels_last)
        return obs


def load_agent(
    given: str | Path, overrides: Sequence[str] = ()
) -> tuple[Path, dict[str, Any], Config, SimSRAgent]:
    """The agent of a checkpoint file, or of a run directory's newest checkpoint, on the CPU:
    -> (its path, its payload, its typed config (``checkpoint.read_with_config``: with
    ``checkpoint.LOAD_SETTINGS`` and ``overrides``), the agent with its weights). Every failure
    is one CheckpointError line."""
    path, payload, typed = checkpoint.read_with_config(given, overrides)
    agent = SimSRAgent(tuple(payload["obs_shape"]), int(payload["action_dim"]), typed.agent)
    agent.load_weights(payload["agent"], path)
    return path, payload, typed, agent


def _frozen_copy(module: torch.nn.Module) -> torch.nn.Module:
    """A target network: a copy that only ever moves by EMA."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target
