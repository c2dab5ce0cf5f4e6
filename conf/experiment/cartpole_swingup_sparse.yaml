# @package _global_
# cartpole_swingup_sparse from pixels with the paper's settings (action repeat 4: its table's
# "otherwise"; it names 2 only for finger_spin and walker_walk, 8 only for cartpole_swingup).
env:
  domain: cartpole
  task: swingup_sparse
  action_repeat: 4
