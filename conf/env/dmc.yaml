# A DeepMind Control Suite task seen from pixels (or its physical state).
domain: cartpole
task: swingup
obs_type: pixels          # pixels | states
action_repeat: 8          # the paper: 2 finger_spin, walker_walk; 8 cartpole_swingup; 4 otherwise
frame_stack: 3
image_size: 84
camera_id: null           # null = 0, or 2 for quadruped
render_quality: default   # default (measured equal to DMC's to <0.1/255) | standard | fast (smoke tests only)
# Natural-video backgrounds (the paper's robustness setting; experiment=natural/<task>): the
# skybox and floor pixels, by MuJoCo's segmentation mask, show a video; the agent is untouched.
background: none          # none (the suite's own) | video
background_source: null   # with video: a directory of video files (e.g. Kinetics' driving_car), or generated
background_eval_source: null  # null: the other half of background_source (files alternate by name; generated: another stream); or a directory / generated
background_grayscale: true    # the paper's grayscale frames; false: colour
