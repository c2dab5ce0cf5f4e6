# @package _global_
# finger_spin from pixels with the paper's settings (action repeat 2).
env:
  domain: finger
  task: spin
  action_repeat: 2
