total_frames: 500000        # environment frames (agent steps x action repeat): the run's clock
seed_steps: 1000            # uniform random actions before any update (the paper's "initial steps")
eval_every_frames: 10000
eval_episodes: 10
eval_at_start: true         # also evaluate the untrained policy at frame 0
eval_seed_offset: 10000     # the eval env's seed = seed + this
eval_video: false           # mp4 of the first eval episode under <run>/videos
log_every_updates: 50
replay_capacity: 100000
checkpoint_every_frames: 50000
keep_checkpoints: 2
accelerator: cpu            # cpu | gpu | auto
devices: 1
num_threads: null           # torch intra-op threads; null = torch's default
deterministic: false        # torch deterministic algorithms (for exact resume tests; slower on GPU)
progress_bar: true
