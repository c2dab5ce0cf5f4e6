# A DeepMind Control Suite task seen from pixels (or its physical state).
domain: cartpole
task: swingup
obs_type: pixels          # pixels | states
action_repeat: 8          # the paper: 2 finger_spin, walker_*; 8 cartpole_*; 4 otherwise
frame_stack: 3
image_size: 84
camera_id: null           # null = 0, or 2 for quadruped
render_quality: default   # default (measured equal to DMC's to <0.1/255) | standard | fast (smoke tests only)
