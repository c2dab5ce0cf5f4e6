# @package _global_
# hopper_hop from pixels with the paper's settings (action repeat 4).
env:
  domain: hopper
  task: hop
  action_repeat: 4
