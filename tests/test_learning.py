"""It learns: SimSR + SAC from states solves cartpole_balance through the real trainer.

The run is ``simsr.train.train`` on the composed ``experiment=learning_test`` config: the
same agent (twin critic, tanh-Gaussian actor, momentum encoder, EMA targets, one update per
agent step after the seed steps) and the paper's full objective (SimSR with the 5-member
latent dynamics ensemble and its NLL), with the MLP state trunk instead of the convs and
narrower layers (see conf/experiment/learning_test.yaml), for 24,000 environment frames
(3,000 agent steps at action repeat 8, 2,750 updates after 250 random seed steps).

The comparison. A uniformly random policy is measured in the same test on an environment
built exactly like the trainer's evaluation env (same task, action repeat, seed), over
5 episodes; the trained policy's last evaluation (5 episodes, deterministic tanh(mean)
actions, at 24,000 frames) must reach at least twice that mean and an absolute floor.

The floor, 700. cartpole_balance rewards lie in [0, 1] per physics step, 1000 steps per
episode, so returns lie in [0, 1000]; the pole starts near upright, so even a useless policy
earns something before it falls. Measured on this machine: the random policy scores ~230
here (192-259 per episode; 235-305 on other seeds); the untrained deterministic policy
(the frame-0 evaluation) 375-615 over seeds 1-7; evaluations before the policy learned to
balance stayed below ~650. A return of 700 needs the pole kept up near the centre for most
of the episode; solved runs score 950-1000. So the floor is above anything an unlearned
policy reached, and both it and 2x random (~460) are far below what learning gives.

Budget and robustness, measured with this config on the project's 2-core machine: final evaluations at 24k frames for seeds 1-6 were 999, 1000, 997,
996, 829, 998 (seed 7, same settings but a denser evaluation schedule: 968); the slowest
seeds cross 700 between 16k and 24k frames, hence 24k and not 20k (seed 4 was 740 at 20k).
The config pins fp32 (bf16 autocast is the pixel trunks' speed switch); with the bf16
default the run learns too (seed 1: 986 at 24k; seeds 2, 3: 960, 997 at 20k).
With one torch thread the run is deterministic on a given machine: seed 1 gave the same
curve unloaded and under load. Wall time of this test: ~55 s on an idle machine, ~110 s with
two other training runs beside it (load average ~3.5 on 2 cores), ~190 s beside a 2-thread
pixel training run and a 2-thread benchmark (load average ~5). One torch thread:
on a shared 2-core machine, 2 threads made these small updates up to ~10x slower, never faster.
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
