# @package _global_
# The CI learning test (tests/test_learning.py): cartpole_balance from its physical state.
# Same agent and objective as the pixel runs (SAC + SimSR with the 5-member latent dynamics
# ensemble, momentum encoder, EMA targets, the paper's learning rates); the encoder is the
# MLP state trunk, and the layers are narrower (128 hidden units, dynamics included through
# agent.hidden_dim) so that the run fits in CI. 24k frames = 3,000 agent steps at action
# repeat 8; seeds 1-6 all scored > 800 at 24k (measured, see the test's docstring).
env:
  domain: cartpole
  task: balance
  obs_type: states
  action_repeat: 8
agent:
  # fp32: bf16 autocast is the conv trunks' speed switch; on this MLP trunk it gains nothing
  # here (59 vs 58 ms/update measured) and the seed measurements above were made in fp32.
  precision: fp32
  batch_size: 128
  hidden_dim: 128
  encoder:
    state_hidden_dim: 64
trainer:
  total_frames: 24000
  seed_steps: 250
  eval_every_frames: 4000
  eval_episodes: 5
  eval_at_start: true
  log_every_updates: 50
  replay_capacity: 24000
  checkpoint_every_frames: 24000
  progress_bar: false
  num_threads: 1   # one thread: on a shared 2-core machine, 2 threads made these small updates ~10x slower
