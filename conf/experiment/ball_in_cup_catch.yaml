# @package _global_
# ball_in_cup_catch from pixels with the paper's settings (action repeat 4).
env:
  domain: ball_in_cup
  task: catch
  action_repeat: 4
