# @package _global_
# cheetah_run from pixels with the paper's settings (action repeat 4).
env:
  domain: cheetah
  task: run
  action_repeat: 4
