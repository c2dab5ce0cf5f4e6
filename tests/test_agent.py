"""One real update through a real Lightning loop: what must move moves, and nothing else."""

import copy

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader, IterableDataset

from conftest import compose
from test_tools import load_tool
from simsr.agent import SimSRAgent

OBS_SHAPE = (9, 32, 32)
ACTION_DIM = 2


class FixedBatches(IterableDataset):
    def __init__(self, batch):
        self.batch = batch

    def __iter__(self):
        while True:
            yield self.batch


def random_batch(batch_size=16, obs_shape=OBS_SHAPE, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randint(0, 256, (batch_size, *obs_shape), dtype=torch.uint8, generator=g),
        "next_obs": torch.randint(0, 256, (batch_size, *obs_shape), dtype=torch.uint8, generator=g),
        "action": torch.rand(batch_size, ACTION_DIM, generator=g) * 2 - 1,
        "reward": torch.rand(batch_size, 1, generator=g),
        "discount": torch.ones(batch_size, 1),
    }


class ReseedEachUpdate(L.Callback):
    def __init__(self, seed):
        self.seed = seed

    def on_train_batch_start(self, *args):
        torch.manual_seed(self.seed)


def fit_updates(agent, updates, batch=None, callbacks=()):
    trainer = L.Trainer(
        accelerator="cpu", max_epochs=1, limit_train_batches=updates, logger=False,
        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
        callbacks=list(callbacks),
    )
    loader = DataLoader(FixedBatches(batch or random_batch()), batch_size=None)
    trainer.fit(agent, loader)
    return trainer


def snapshot(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def make_agent(overrides=()):
    cfg = compose(["experiment=smoke", *overrides])
    torch.manual_seed(0)
    return SimSRAgent(OBS_SHAPE, ACTION_DIM, cfg.agent), cfg


def changed(before, after, prefix):
    keys = [k for k in before if k.startswith(prefix) and before[k].is_floating_point()]
    assert keys, prefix
    return any(not torch.equal(before[k], after[k]) for k in keys)


def test_one_update_moves_every_trained_group():
    agent, _ = make_agent()
    before = snapshot(agent)
    fit_updates(agent, 1)
    after = snapshot(agent)
    for group in ["trunk.", "projection.", "critic.", "actor.", "objective.dynamics.", "log_alpha",
                  "momentum_trunk.", "momentum_projection.", "critic_target."]:
        assert changed(before, after, group), f"{group} did not change"
    assert int(agent.num_updates) == 1


@pytest.mark.parametrize("encoder_update", ["per_loss", "summed"])
def test_encoder_step_is_one_adam_step_per_loss_or_one_on_the_sum(encoder_update):
    """Adam's first step moves a parameter by -lr * g / (|g| + eps). per_loss: the encoder takes
    the critic's step on the critic loss's gradient and the encoder's step on the SimSR + NLL
    gradient, both taken at the starting parameters; summed: one step on the sum."""
    agent, cfg = make_agent([f"agent.encoder_update={encoder_update}"])
    twin, _ = make_agent([f"agent.encoder_update={encoder_update}"])
    batch = random_batch()
    encoder = [*twin.trunk.parameters(), *twin.projection.parameters()]
    torch.manual_seed(7)  # the draws of one training_step, in its order
    features, next_features, latents = twin.encode(batch)
    g_critic = torch.autograd.grad(twin.critic_loss(latents, next_features, batch), encoder, retain_graph=True)
    g_repr = torch.autograd.grad(twin.objective(latents, batch)[0], encoder)

    before = [p.detach().clone() for p in [*agent.trunk.parameters(), *agent.projection.parameters()]]
    fit_updates(agent, 1, batch, callbacks=[ReseedEachUpdate(7)])
    after = [*agent.trunk.parameters(), *agent.projection.parameters()]

    def adam_first_step(g, lr):
        return -lr * g / (g.abs() + 1e-8)

    lr_critic, lr_encoder = cfg.agent.optim.critic_lr, cfg.agent.optim.encoder_lr
    for p0, p1, gc, gr in zip(before, after, g_critic, g_repr):
        if encoder_update == "per_loss":
            expected = adam_first_step(gc, lr_critic) + adam_first_step(gr, lr_encoder)
        else:
            expected = adam_first_step(gc + gr, lr_encoder)
        # atol: float32 rounding of two successive steps on parameters ~0.1 (a step is ~1e-3)
        torch.testing.assert_close(p1.detach() - p0, expected, rtol=1e-4, atol=1e-7)


def load_into_official_flow(agent, cfg):
    """tools/bench_update.py's reference: the official code's update written out plainly (each
    loss re-encodes its inputs after the previous loss's step), holding the agent's weights."""
    reference = load_tool("bench_update").OfficialStyleUpdate(OBS_SHAPE, ACTION_DIM, cfg.agent)
    pairs = [("trunk", "trunk"), ("projection", "projection"), ("critic", "critic"), ("actor", "actor"),
             ("target_trunk", "momentum_trunk"), ("target_projection", "momentum_projection"),
             ("critic_target", "critic_target"), ("objective", "objective")]
    for ref_name, agent_name in pairs:
        getattr(reference, ref_name).load_state_dict(getattr(agent, agent_name).state_dict())
    with torch.no_grad():
        reference.log_alpha.copy_(agent.log_alpha)
    return reference, pairs


@pytest.mark.parametrize("encoder_update", ["sequential", "per_loss"])
def test_sequential_update_is_the_official_flow(encoder_update):
    """sequential matches the official flow to float rounding over 3 updates (Adam's first step
    is sign-like; the later ones expose where each gradient was taken); per_loss, which takes
    both encoder gradients at the same parameters, must not."""
    agent, cfg = make_agent([f"agent.encoder_update={encoder_update}", "agent.optim.fused=false"])
    reference, pairs = load_into_official_flow(agent, cfg)
    batch, updates = random_batch(), 3
    fit_updates(agent, updates, batch, callbacks=[ReseedEachUpdate(7)])
    for _ in range(updates):
        torch.manual_seed(7)
        reference.update(batch)

    worst = 0.0
    for ref_name, agent_name in pairs:
        ours, theirs = getattr(agent, agent_name).state_dict(), getattr(reference, ref_name).state_dict()
        for key in ours:
            worst = max(worst, (ours[key] - theirs[key]).abs().max().item())
    worst = max(worst, (agent.log_alpha - reference.log_alpha).abs().item())
    if encoder_update == "sequential":
        assert worst < 1e-5, worst  # float32 rounding, parameters ~0.1, steps ~1e-3
    else:
        assert worst > 1e-4, worst


def test_targets_move_only_by_ema():
    agent, cfg = make_agent()
    before = snapshot(agent)
    fit_updates(agent, 1)  # update 0 also updates the targets (every 2, starting at 0)
    after = snapshot(agent)
    pairs = [("momentum_trunk.", "trunk.", cfg.agent.critic.encoder_tau),
             ("momentum_projection.", "projection.", cfg.agent.critic.encoder_tau),
             ("critic_target.", "critic.", cfg.agent.critic.target_tau)]
    for target, online, tau in pairs:
        for key in [k for k in before if k.startswith(target)]:
            source = online + key[len(target):]
            expected = tau * after[source] + (1 - tau) * before[key]
            torch.testing.assert_close(after[key], expected, rtol=1e-5, atol=1e-7)


def test_targets_wait_for_their_update_period():
    agent, _ = make_agent()
    fit_updates(agent, 1)
    before = snapshot(agent)
    agent.num_updates.fill_(1)  # an odd update: no target or actor step
    fit_updates(agent, 1)
    after = snapshot(agent)
    assert not changed(before, after, "momentum_trunk.")
    assert not changed(before, after, "critic_target.")
    assert not changed(before, after, "actor.")
    assert changed(before, after, "critic.")


def test_actor_loss_never_changes_conv_weights():
    # Freeze every optimiser but the actor's and temperature's: the trunk must not move at all.
    agent, _ = make_agent(["agent.optim.critic_lr=0", "agent.optim.encoder_lr=0",
                           "agent.optim.objective_lr=0", "agent.optim.objective_weight_decay=0"])
    before = snapshot(agent)
    fit_updates(agent, 1)
    after = snapshot(agent)
    assert changed(before, after, "actor.")
    for key in before:
        if key.startswith(("trunk.", "projection.")):
            assert torch.equal(before[key], after[key]), key

    features, _, latents = agent.encode(random_batch())
    actor_loss, alpha_loss, _ = agent.actor_loss(features, latents.z)
    agent.zero_grad(set_to_none=True)
    (actor_loss + alpha_loss).backward()
    assert all(p.grad is None for p in agent.trunk.parameters())
    assert all(p.grad is None for p in agent.projection.parameters())


def test_simsr_basic_has_no_dynamics_and_still_trains_the_encoder():
    agent, _ = make_agent(["agent/objective=simsr_basic"])
    assert not list(agent.objective.parameters())
    before = snapshot(agent)
    fit_updates(agent, 1)
    assert changed(before, snapshot(agent), "trunk.")


def test_act_is_deterministic_without_sampling_and_bounded():
    agent, _ = make_agent()
    obs = random_batch(1)["obs"][0].numpy()
    a1, a2 = agent.act(obs, sample=False), agent.act(obs, sample=False)
    assert a1.shape == (ACTION_DIM,) and (abs(a1) < 1).all()
    assert (a1 == a2).all()
    samples = [agent.act(obs, sample=True) for _ in range(5)]
    assert any((s != samples[0]).any() for s in samples[1:])


@pytest.mark.parametrize("precision,channels_last", [("bf16", True)])
def test_fast_switches_run_and_agree_roughly(precision, channels_last):
    fp32, _ = make_agent()
    fast, _ = make_agent([f"agent.precision={precision}", f"agent.channels_last={channels_last}"])
    fast.load_state_dict(fp32.state_dict())
    batch = random_batch()
    with torch.no_grad():
        _, _, lat32 = fp32.encode(batch)
        _, _, latfast = fast.encode(batch)
    assert latfast.z.dtype == torch.float32
    torch.testing.assert_close(latfast.z, lat32.z, atol=5e-2, rtol=0)
