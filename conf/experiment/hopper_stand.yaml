# @package _global_
# hopper_stand from pixels with the paper's settings (action repeat 4).
env:
  domain: hopper
  task: stand
  action_repeat: 4
