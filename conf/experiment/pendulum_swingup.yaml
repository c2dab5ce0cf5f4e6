# @package _global_
# pendulum_swingup from pixels with the paper's settings (action repeat 4).
env:
  domain: pendulum
  task: swingup
  action_repeat: 4
