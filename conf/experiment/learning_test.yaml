# @package _global_
# The CI learning test (tests/test_learning.py): cartpole_balance from its physical state.
# Same agent and objective (SimSR with the dynamics ensemble) as the pixel runs; the
# encoder is the MLP state trunk, and the nets are narrower so that the run fits in CI.
env:
  domain: cartpole
  task: balance
  obs_type: states
  action_repeat: 8
agent:
  batch_size: 128
  hidden_dim: 128
  encoder:
    state_hidden_dim: 64
  objective:
    hidden_dim: 128
trainer:
  total_frames: 20000
  seed_steps: 250
  eval_every_frames: 4000
  eval_episodes: 5
  eval_at_start: true
  log_every_updates: 50
  replay_capacity: 20000
  checkpoint_every_frames: 20000
  progress_bar: false
  num_threads: 1
