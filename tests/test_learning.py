"""It learns: SimSR + SAC from states solves cartpole_balance through the real trainer.

The run is ``simsr.train.train`` on the composed ``experiment=learning_test`` config: the
same agent (twin critic, tanh-Gaussian actor, momentum encoder, EMA targets, one update per
agent step after the seed steps) and the paper's full objective (SimSR with the 5-member
latent dynamics ensemble and its NLL), with the MLP state trunk instead of the convs and
narrower layers (see conf/experiment/learning_test.yaml), for 20,000 environment frames
(2,500 agent steps at action repeat 8, ~2,250 updates).

The comparison. A uniformly random policy is measured in the same test on an environment
built exactly like the trainer's evaluation env (same task, action repeat, seed), over
5 episodes; the trained policy's last evaluation (5 episodes, deterministic tanh(mean)
actions, at 20,000 frames) must reach at least twice that mean and an absolute floor.

The floor, 700. cartpole_balance rewards lie in [0, 1] per physics step, 1000 steps per
episode, so returns lie in [0, 1000]; the pole starts near upright, which is why doing
nothing useful already earns something. Measured on this machine: the random policy
scores ~260 (235-305 per episode); the untrained deterministic policy (frame-0 evaluation)
376-461 over seeds 1-4; no evaluation before learning set in exceeded ~620. A return of
700 needs the pole balanced near the centre for most of the episode, which no policy
we saw reach it without having learned to balance; solved runs score 950-1000.

Budget and robustness (measured on the 2-core CI machine while it was loaded by other
jobs; see the report in benchmarks/README.md): seeds 1-4 all cleared the floor with margin
at 20k frames (final evaluations 950-1000 with the config's widths), and the whole test
takes ~1.5-2.5 minutes. One torch thread: on a shared 2-core machine more threads than free
cores makes each update several times slower, never faster, for nets this small.
"""

from __future__ import annotations

import csv
import time

import numpy as np
import pytest
import torch

from conftest import compose

EXPERIMENT = "learning_test"
RANDOM_EPISODES = 5
RETURN_FLOOR = 700.0
RANDOM_FACTOR = 2.0


def random_policy_returns(cfg, episodes: int, seed: int) -> list[float]:
    """Uniform random actions in [-1, 1] on an env built like the trainer's eval env."""
    from simsr.train import build_env

    env = build_env(cfg.env, cfg.seed + cfg.trainer.eval_seed_offset)
    rng = np.random.default_rng(seed)
    returns = []
    for _ in range(episodes):
        env.reset()
        done, total = False, 0.0
        while not done:
            action = rng.uniform(-1.0, 1.0, env.action_dim).astype(np.float32)
            _, reward, _, done = env.step(action)
            total += reward
        returns.append(total)
    env.close()
    return returns


def read_eval_csv(path) -> list[dict]:
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


@pytest.mark.slow
def test_simsr_sac_from_states_learns_cartpole_balance(tmp_path):
    from simsr.train import train

    cfg = compose([f"experiment={EXPERIMENT}"])
    assert cfg.env.obs_type == "states" and cfg.agent.objective.name == "simsr"
    assert cfg.agent.objective.num_members > 1, "the learning test covers the dynamics ensemble"

    random_returns = random_policy_returns(cfg, RANDOM_EPISODES, seed=cfg.seed)
    random_mean = float(np.mean(random_returns))

    threads = torch.get_num_threads()
    start = time.perf_counter()
    try:
        train(cfg, tmp_path)
    finally:
        torch.set_num_threads(threads)  # the config pins 1 thread; give the other tests theirs
    minutes = (time.perf_counter() - start) / 60

    curve = read_eval_csv(tmp_path / "eval.csv")
    frames = [int(r["frames"]) for r in curve]
    returns = [round(r["return_mean"], 1) for r in curve]
    final = curve[-1]
    report = (f"random policy {random_mean:.1f} ({np.round(random_returns, 1).tolist()}); "
              f"eval curve {list(zip(frames, returns))}; training took {minutes:.1f} min")
    print(report)
    assert frames[-1] == cfg.trainer.total_frames, report
    assert final["episodes"] == cfg.trainer.eval_episodes, report
    assert final["return_mean"] >= RANDOM_FACTOR * random_mean, report
    assert final["return_mean"] >= RETURN_FLOOR, report
