# @package _global_
# reacher_easy from pixels with the paper's settings (action repeat 4).
env:
  domain: reacher
  task: easy
  action_repeat: 4
