# @package _global_
# cartpole_swingup from pixels with the paper's settings (action repeat 8).
env:
  domain: cartpole
  task: swingup
  action_repeat: 8
