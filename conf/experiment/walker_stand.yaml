# @package _global_
# walker_stand from pixels with the paper's settings (action repeat 4: its table's
# "otherwise"; it names 2 only for finger_spin and walker_walk, 8 only for cartpole_swingup).
env:
  domain: walker
  task: stand
  action_repeat: 4
