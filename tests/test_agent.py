"""One real update through a real Lightning loop: what must move moves, and nothing else."""

import pytest
import torch

from simsr.agent import SimSRAgent
from simsr.config import compose
from simsr.errors import CheckpointError
from simsr.testing import (
    FP32_ROUNDING,
    GRADIENT_ROUNDING,
    OfficialStyleUpdate,
    ReseedEachUpdate,
    fit_updates,
    random_batch,
    single_thread,
)

OBS_SHAPE = (9, 32, 32)
ACTION_DIM = 2


@pytest.fixture
def one_thread():
    with single_thread():
        yield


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
    fit_updates(agent, random_batch(), 1)
    after = snapshot(agent)
    for group in [
        "trunk.",
        "projection.",
        "critic.",
        "actor.",
        "objective.dynamics.",
        "log_alpha",
        "momentum_trunk.",
        "momentum_projection.",
        "critic_target.",
    ]:
        assert changed(before, after, group), f"{group} did not change"
    assert int(agent.num_updates) == 1


@pytest.mark.parametrize("encoder_update", ["per_loss", "summed"])
def test_encoder_step_is_one_adam_step_per_loss_or_one_on_the_sum(encoder_update, one_thread):
    """Adam's first step moves a parameter by -lr * g / (|g| + eps). per_loss: the encoder takes
    the critic's step on the critic loss's gradient and the encoder's step on the SimSR + NLL
    gradient, both taken at the starting parameters; summed: one step on the sum. The
    gradients come from the official-style reference holding the agent's starting weights."""
    agent, cfg = make_agent([f"agent.encoder_update={encoder_update}"])
    reference = OfficialStyleUpdate(OBS_SHAPE, ACTION_DIM, cfg.agent).load_agent(agent)
    batch = random_batch()
    encoder = reference.encoder_parameters()
    torch.manual_seed(7)  # the draws of one training_step, in its order: critic, then representation
    g_critic = torch.autograd.grad(reference.critic_loss(batch), encoder)
    g_repr = torch.autograd.grad(reference.representation_loss(batch), encoder)

    before = [p.detach().clone() for p in [*agent.trunk.parameters(), *agent.projection.parameters()]]
    fit_updates(agent, batch, 1, callbacks=[ReseedEachUpdate(7)])
    after = [p.detach() for p in [*agent.trunk.parameters(), *agent.projection.parameters()]]

    def adam_first_step(g, lr):
        return -lr * g / (g.abs() + 1e-8)

    lr_critic, lr_encoder = cfg.agent.optim.critic_lr, cfg.agent.optim.encoder_lr
    steps = 2 if encoder_update == "per_loss" else 1
    for p0, p1, gc, gr in zip(before, after, g_critic, g_repr):
        if encoder_update == "per_loss":
            expected = adam_first_step(gc, lr_critic) + adam_first_step(gr, lr_encoder)
        else:
            expected = adam_first_step(gc + gr, lr_encoder)
        # Each step rounds the parameter (u |p|) and its own arithmetic (a few u of lr); a
        # gradient that differs by a relative rho moves a first step by at most lr rho / 4
        # (d/dg of lr g / (|g| + eps) peaks at |g| = eps).
        tolerance = steps * (FP32_ROUNDING * (p0.abs() + 4 * lr_critic) + lr_critic * GRADIENT_ROUNDING / 4)
        error = ((p1 - p0) - expected).abs()
        assert (error <= tolerance).all(), (error - tolerance).max().item()


@pytest.mark.parametrize("encoder_update", ["sequential", "per_loss"])
def test_sequential_update_is_the_official_flow(encoder_update, one_thread):
    """sequential matches the official flow to float rounding over 3 updates (Adam's first step
    is sign-like; the later ones expose where each gradient was taken); per_loss, which takes
    both encoder gradients at the same parameters, must not."""
    agent, cfg = make_agent([f"agent.encoder_update={encoder_update}", "agent.optim.fused=false"])
    reference = OfficialStyleUpdate(OBS_SHAPE, ACTION_DIM, cfg.agent).load_agent(agent)
    batch, updates = random_batch(), 3
    fit_updates(agent, batch, updates, callbacks=[ReseedEachUpdate(7)])
    for _ in range(updates):
        torch.manual_seed(7)
        reference.update(batch)

    worst = (agent.log_alpha - reference.log_alpha).abs().item()
    for name in OfficialStyleUpdate.MODULES:
        ours, theirs = getattr(agent, name).state_dict(), getattr(reference, name).state_dict()
        for key in ours:
            worst = max(worst, (ours[key] - theirs[key]).abs().max().item())
    # Single-threaded, the flows run the same kernels on the same shapes and differ only by
    # the rounding of sums taken in another order (the reference encodes obs three times and
    # adds the branches' gradients): a relative gradient difference of at most
    # GRADIENT_ROUNDING. An Adam step (invariant to scaling its gradients) moves by at most
    # (1 + sqrt(t)) lr rho <= 3 lr rho at its t-th step for t <= 3; the encoder takes 6 steps
    # in 3 updates, and every step also rounds the parameter (u |p|, |p| < 2):
    bound = 6 * (3 * 1e-3 * GRADIENT_ROUNDING + 2 * FP32_ROUNDING)  # 4.5e-6; measured 2e-7
    if encoder_update == "sequential":
        assert worst < bound, worst
    else:
        assert worst > 100 * bound, worst  # measured 8e-3: where the gradients are taken matters


def test_targets_move_only_by_ema():
    agent, cfg = make_agent()
    before = snapshot(agent)
    fit_updates(agent, random_batch(), 1)  # update 0 also updates the targets (every 2, starting at 0)
    after = snapshot(agent)
    pairs = [
        ("momentum_trunk.", "trunk.", cfg.agent.critic.encoder_tau),
        ("momentum_projection.", "projection.", cfg.agent.critic.encoder_tau),
        ("critic_target.", "critic.", cfg.agent.critic.target_tau),
    ]
    for target, online, tau in pairs:
        for key in [k for k in before if k.startswith(target)]:
            source = online + key[len(target) :]
            expected = tau * after[source] + (1 - tau) * before[key]
            torch.testing.assert_close(after[key], expected, rtol=1e-5, atol=1e-7)


def test_targets_wait_for_their_update_period():
    agent, _ = make_agent()
    fit_updates(agent, random_batch(), 1)
    before = snapshot(agent)
    agent.num_updates.fill_(1)  # an odd update: no target or actor step
    fit_updates(agent, random_batch(), 1)
    after = snapshot(agent)
    assert not changed(before, after, "momentum_trunk.")
    assert not changed(before, after, "critic_target.")
    assert not changed(before, after, "actor.")
    assert changed(before, after, "critic.")


def adam_steps(agent, role) -> int:
    """How many steps the role's Adam has taken (0 before its first)."""
    counts = {int(state["step"]) for state in agent.role_optimizers[role].state.values()}
    assert len(counts) <= 1, counts
    return counts.pop() if counts else 0


@pytest.mark.parametrize("seed_end_updates, updates, steps", [(0, 2, 2), (4, 4, 1)])
def test_seed_end_updates_run_sac_aes_burst_on_its_schedule(seed_end_updates, updates, steps):
    """agent.seed_end_updates=N: the first training step makes N updates, each with the actor,
    temperature and target steps too (SAC-AE's burst, its step counter standing still); the
    next steps are one update each on the usual schedule. 0: one update per step from the first."""
    agent, _ = make_agent([f"agent.seed_end_updates={seed_end_updates}"])
    target_moves = []
    move_targets = agent.update_targets
    agent.update_targets = lambda: (target_moves.append(agent.update_count), move_targets())
    # the burst draws its batches within one training step, from a loader of ``updates`` batches
    trainer = fit_updates(agent, random_batch(), updates)
    assert trainer.fit_loop.epoch_loop.batch_progress.total.completed == steps
    assert int(agent.num_updates) == updates == adam_steps(agent, "critic")
    actor_steps = updates if seed_end_updates else 1  # every 2 updates, from update 0
    assert adam_steps(agent, "actor") == adam_steps(agent, "alpha") == actor_steps == len(target_moves)
    if seed_end_updates:
        before = snapshot(agent)
        fit_updates(agent, random_batch(), 2)  # updates 4 and 5: the actor and targets on 4 only
        assert int(agent.num_updates) == updates + 2 and adam_steps(agent, "critic") == 2
        assert adam_steps(agent, "actor") == 1 and target_moves == [0, 1, 2, 3, 4]
        assert changed(before, snapshot(agent), "critic_target.")


def test_actor_loss_never_changes_conv_weights():
    # Freeze every optimiser but the actor's and temperature's: the trunk must not move at all.
    agent, _ = make_agent(
        [
            "agent.optim.critic_lr=0",
            "agent.optim.encoder_lr=0",
            "agent.optim.objective_lr=0",
            "agent.optim.objective_weight_decay=0",
        ]
    )
    # And no gradient path may reach it: with grad on, the actor reads detached features, and
    # the critic judging the actor's action (an action with grad) reads a detached latent.
    leaks = []

    def actor_input(module, inputs):
        if torch.is_grad_enabled() and inputs[0].requires_grad:
            leaks.append("actor features")

    def critic_input(module, inputs):
        z, action = inputs
        if action.requires_grad and z.requires_grad:
            leaks.append("critic latent in the actor loss")

    hooks = [
        agent.actor.register_forward_pre_hook(actor_input),
        agent.critic.register_forward_pre_hook(critic_input),
    ]
    before = snapshot(agent)
    fit_updates(agent, random_batch(), 1)
    after = snapshot(agent)
    for hook in hooks:
        hook.remove()
    assert changed(before, after, "actor.")
    for key in before:
        if key.startswith(("trunk.", "projection.")):
            assert torch.equal(before[key], after[key]), key
    assert not leaks, leaks


def test_simsr_basic_has_no_dynamics_and_still_trains_the_encoder():
    agent, _ = make_agent(["agent/objective=simsr_basic"])
    assert not list(agent.objective.parameters())
    before = snapshot(agent)
    fit_updates(agent, random_batch(), 1)
    assert changed(before, snapshot(agent), "trunk.")


@pytest.mark.parametrize(
    "objective, crop, momentum_rows",
    [  # rows the momentum trunk encodes per update, in units of the batch
        ("simsr", [], 2),  # z_hat (the dynamics' input) and z_hat_next (the target critic's)
        ("simsr_basic", [], 1),  # z_hat_next only: the next latents stand in for the dynamics
        ("none", [], 1),
        ("dbc", [], 1),
        ("curl", ["agent.crop_size=24"], 2),  # z_hat_next and the positive crop, not obs
    ],
)
def test_the_momentum_encoder_encodes_only_what_the_update_reads(objective, crop, momentum_rows):
    agent, _ = make_agent([f"agent/objective={objective}", *crop])
    batch, rows = random_batch(), []
    agent.momentum_trunk.register_forward_hook(lambda _m, inputs, _out: rows.append(inputs[0].shape[0]))
    fit_updates(agent, batch, 1)
    assert rows == [momentum_rows * batch["obs"].shape[0]]


def test_act_is_deterministic_without_sampling_and_bounded():
    agent, _ = make_agent()
    obs = random_batch(1)["obs"][0].numpy()
    a1, a2 = agent.act(obs, sample=False), agent.act(obs, sample=False)
    assert a1.shape == (ACTION_DIM,) and (abs(a1) < 1).all()
    assert (a1 == a2).all()
    samples = [agent.act(obs, sample=True) for _ in range(5)]
    assert any((s != samples[0]).any() for s in samples[1:])


@pytest.mark.parametrize(
    "encoder_update, critic_holds_encoder",
    [("per_loss", True), ("sequential", True), ("summed", False)],
)
def test_each_update_strategy_owns_its_parameter_groups(encoder_update, critic_holds_encoder):
    agent, _ = make_agent([f"agent.encoder_update={encoder_update}"])
    groups = agent.update_strategy.parameter_groups(agent)
    assert list(groups) == ["critic", "encoder", "actor", "alpha", "objective"]
    encoder = {id(p) for p in [*agent.trunk.parameters(), *agent.projection.parameters()]}
    critic = {id(p) for p in groups["critic"]}
    assert encoder <= critic if critic_holds_encoder else not encoder & critic
    assert {id(p) for p in groups["encoder"]} == encoder


def test_an_objective_without_parameters_has_no_optimiser():
    agent, _ = make_agent(["agent/objective=simsr_basic"])
    agent.configure_optimizers()
    assert agent.optimizer_roles == ["critic", "encoder", "actor", "alpha"]


def continued(saved_agent, as_list: bool, updates: int):
    """A fresh agent given ``saved_agent``'s weights and optimiser states (keyed by role, or
    as the list a checkpoint of the positional format holds), after ``updates`` more updates."""
    agent, _ = make_agent()
    agent.load_state_dict(saved_agent.state_dict())
    states = saved_agent.optimizer_states()
    agent.resume(list(states.values()) if as_list else states, rng=None)
    fit_updates(agent, random_batch(), updates, callbacks=[ReseedEachUpdate(7)])
    return agent


@pytest.mark.parametrize("as_list", [False, True], ids=["by_role", "positional"])
def test_optimiser_states_resume_the_update_exactly(as_list, one_thread):
    straight, _ = make_agent()
    fit_updates(straight, random_batch(), 4, callbacks=[ReseedEachUpdate(7)])
    first, _ = make_agent()
    fit_updates(first, random_batch(), 2, callbacks=[ReseedEachUpdate(7)])
    assert list(first.optimizer_states()) == ["critic", "encoder", "actor", "alpha", "objective"]
    resumed = continued(first, as_list, 2)
    ours, theirs = snapshot(resumed), snapshot(straight)
    assert ours.keys() == theirs.keys()
    for key in ours:
        assert torch.equal(ours[key], theirs[key]), key


def test_optimiser_states_of_other_roles_are_refused_in_one_line():
    agent, _ = make_agent()
    agent.configure_optimizers()
    states = agent.optimizer_states()
    with pytest.raises(CheckpointError, match="^the checkpoint holds optimiser states for critic, this"):
        agent.load_optimizer_states({"critic": states["critic"]})
    with pytest.raises(CheckpointError, match="^the checkpoint holds 2 optimiser states, this agent has 5"):
        agent.load_optimizer_states(list(states.values())[:2])
    swapped = {**states, "critic": states["actor"], "actor": states["critic"]}
    with pytest.raises(CheckpointError, match="^the critic optimiser's saved state does not fit: "):
        agent.load_optimizer_states(swapped)
