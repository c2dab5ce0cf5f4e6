# @package _global_
# walker_walk from pixels with the paper's settings (action repeat 2).
env:
  domain: walker
  task: walk
  action_repeat: 2
