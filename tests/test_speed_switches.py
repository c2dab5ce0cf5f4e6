"""The speed switches (agent.precision, agent.channels_last, agent.compile) change how fast an
update runs, not what it computes: what the losses see stays fp32, layouts and parameter names
stay as they are, and the switched agent computes the same update as the plain one.
(Timing lives in tools/bench_update.py, not here.)"""

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader

from conftest import compose
from simsr.agent import SimSRAgent
from simsr.objectives import simsr_distances
from test_agent import ACTION_DIM, OBS_SHAPE, FixedBatches, random_batch

PLAIN = ["agent.precision=fp32", "agent.channels_last=false", "agent.compile=false"]


def make(overrides=(), seed=0):
    cfg = compose(["experiment=smoke", *PLAIN, *overrides])
    torch.manual_seed(seed)
    return SimSRAgent(OBS_SHAPE, ACTION_DIM, cfg.agent)


def twin(agent, overrides):
    """An agent with other switches and exactly `agent`'s weights."""
    other = make(overrides, seed=1)
    other.load_state_dict(agent.state_dict())
    return other


def one_update_outputs(agent, batch, seed=0):
    """training_step's metrics of one update through a real Trainer (same RNG draws)."""
    outputs = {}

    class Keep(L.Callback):
        def on_train_batch_end(self, trainer, module, out, *_):
            outputs.update({k: float(v) for k, v in out.items()})

    trainer = L.Trainer(accelerator="cpu", max_epochs=1, limit_train_batches=1, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, callbacks=[Keep()])
    torch.manual_seed(seed)
    trainer.fit(agent, DataLoader(FixedBatches(batch), batch_size=None))
    return outputs


def test_bf16_autocasts_only_the_conv_trunk():
    agent = make(["agent.precision=bf16"])
    batch = random_batch()
    seen = {}

    def record(name):
        def hook(module, inputs, output):
            seen.setdefault(name, output.dtype)  # returns None: the output is left alone
        return hook

    hooks = [getattr(agent, name).register_forward_hook(record(name))
             for name in ("trunk", "momentum_trunk", "projection", "momentum_projection")]
    features, next_features, latents = agent.encode(batch)
    for h in hooks:
        h.remove()
    assert seen["trunk"] == seen["momentum_trunk"] == torch.bfloat16  # the convs ran in bf16
    assert seen["projection"] == seen["momentum_projection"] == torch.float32
    assert features.dtype == next_features.dtype == torch.float32
    for name in ("z", "z_next", "z_hat", "z_hat_next"):
        z = getattr(latents, name)
        assert z.dtype == torch.float32, name
        torch.testing.assert_close(z.norm(dim=-1), torch.ones(len(z)), atol=1e-6, rtol=0)
    prediction, target = simsr_distances(latents.z, latents.z_hat, batch["reward"], 0.99)
    assert prediction.dtype == target.dtype == torch.float32
    critic_loss = agent.critic_loss(latents, next_features, batch)
    repr_loss, metrics = agent.objective(latents, batch)
    actor_loss, alpha_loss, actor_metrics = agent.actor_loss(features, latents.z)
    _, log_prob, _ = agent.actor(features.detach(), sample=True)
    for value in [critic_loss, repr_loss, actor_loss, alpha_loss, log_prob,
                  *metrics.values(), *actor_metrics.values()]:
        assert value.dtype == torch.float32


def test_bf16_update_stays_close_to_fp32():
    plain = make()
    fast = twin(plain, ["agent.precision=bf16", "agent.channels_last=true"])
    batch = random_batch()
    ref, out = one_update_outputs(plain, batch), one_update_outputs(fast, batch)
    assert ref.keys() == out.keys()
    for key in ("critic_loss", "simsr_loss", "dynamics_nll", "actor_loss", "entropy"):
        assert abs(out[key] - ref[key]) <= 0.05 * abs(ref[key]) + 0.02, (key, out[key], ref[key])


def test_channels_last_is_the_same_update_in_another_layout():
    plain = make()
    fast = twin(plain, ["agent.channels_last=true"])
    assert fast.trunk.convs[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert list(fast.state_dict()) == list(plain.state_dict())
    batch = random_batch()
    with torch.no_grad():
        f_plain, n_plain, _ = plain.encode(batch)
        f_fast, n_fast, _ = fast.encode(batch)
    torch.testing.assert_close(f_fast, f_plain, rtol=1e-5, atol=1e-5)  # same (C, H, W) flatten order
    torch.testing.assert_close(n_fast, n_plain, rtol=1e-5, atol=1e-5)
    ref, out = one_update_outputs(plain, batch), one_update_outputs(fast, batch)
    for key, value in ref.items():
        assert out[key] == pytest.approx(value, rel=1e-4, abs=1e-5), key


def test_switches_are_pixel_only_and_states_agents_ignore_them():
    cfg = compose(["experiment=smoke", "env.obs_type=states", "agent.channels_last=true",
                   "agent.compile=true"])
    agent = SimSRAgent((5,), ACTION_DIM, cfg.agent)
    assert not agent.channels_last
    assert not hasattr(agent.trunk, "_compiled_call_impl") or agent.trunk._compiled_call_impl is None


def test_compile_keeps_names_and_computes_what_eager_does():
    plain = make()
    fast = twin(plain, ["agent.compile=true"])
    assert list(fast.state_dict()) == list(plain.state_dict())  # Module.compile: in place
    batch = random_batch()
    with torch.no_grad():
        f_plain, _, lat_plain = plain.encode(batch)
        f_fast, _, lat_fast = fast.encode(batch)
    torch.testing.assert_close(f_fast, f_plain, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(lat_fast.z_hat, lat_plain.z_hat, rtol=1e-4, atol=1e-5)
    ref, out = one_update_outputs(plain, batch), one_update_outputs(fast, batch)
    for key, value in ref.items():
        assert out[key] == pytest.approx(value, rel=1e-3, abs=1e-4), key
    obs = batch["obs"][0].numpy()
    assert (fast.act(obs, sample=False) == fast.act(obs, sample=False)).all()
