# @package _global_
# walker_run from pixels with the paper's settings (action repeat 2).
env:
  domain: walker
  task: run
  action_repeat: 2
