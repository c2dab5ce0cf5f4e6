# @package _global_
# A few-minute end-to-end run on a laptop CPU: tiny images, small nets, fast rendering.
# Not for results: the "fast" render setting changes pixels.
env:
  domain: cartpole
  task: swingup
  action_repeat: 8
  image_size: 32
  render_quality: fast
agent:
  batch_size: 32
  hidden_dim: 64
  encoder:
    num_layers: 2
    num_filters: 8
trainer:
  total_frames: 4000
  seed_steps: 100
  eval_every_frames: 2000
  eval_episodes: 2
  log_every_updates: 10
  replay_capacity: 5000
  checkpoint_every_frames: 2000
