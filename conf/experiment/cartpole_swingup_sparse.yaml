# @package _global_
# cartpole_swingup_sparse from pixels with the paper's settings (action repeat 8).
env:
  domain: cartpole
  task: swingup_sparse
  action_repeat: 8
