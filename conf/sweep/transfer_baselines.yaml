# @package _global_
# The encoder-transfer figure, step 1 (the paper's generalization experiment): SimSR on
# walker_walk (the source encoders, one per seed), and on walker_stand and walker_run SimSR
# (the specialised encoder) and SAC learning its own encoder (agent/objective=none); the
# walker_walk SAC runs come along, a line of the default-setting figure. 3 x 2 x 5 = 30 runs;
# the walker_walk ones are runs of +sweep=default (the same directories: done there, nothing
# to do here).
#   python -m simsr.train -m +sweep=transfer_baselines hydra/launcher=slurm trainer.accelerator=gpu
# Step 2, once the walker_walk runs are complete: +sweep=transfer.
hydra:
  sweeper:
    params:
      experiment: walker_walk,walker_stand,walker_run
      agent/objective: simsr,none
      seed: 1,2,3,4,5
