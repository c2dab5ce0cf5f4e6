# @package _global_
# walker_stand from pixels with the paper's settings (action repeat 2).
env:
  domain: walker
  task: stand
  action_repeat: 2
