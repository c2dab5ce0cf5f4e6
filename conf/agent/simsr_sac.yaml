# SAC + a representation objective; values from the paper's Table "Hyperparameters used for DMC experiments".
batch_size: 128
discount: 0.99
init_temperature: 0.1
latent_dim: 50
hidden_dim: 1024

encoder:
  num_layers: 4
  num_filters: 32
  projection_hidden_dim: 0   # 0 = one Linear to latent_dim (paper text, official code); 1024 = the pseudocode's mlp
  normalize: true            # L2-normalise latents (the paper's ablation turns this off)
  state_hidden_dim: 256      # trunk width for states observations

actor:
  log_std_min: -10.0
  log_std_max: 2.0
  update_every: 2            # actor and temperature every 2 updates

critic:
  target_tau: 0.01           # Q heads EMA
  encoder_tau: 0.05          # momentum encoder EMA
  target_update_every: 2

optim:
  critic_lr: 1.0e-3
  encoder_lr: 1.0e-3
  actor_lr: 1.0e-3
  objective_lr: 1.0e-3
  objective_weight_decay: 1.0e-7   # official dynamics optimiser
  alpha_lr: 1.0e-4
  betas: [0.9, 0.999]
  alpha_betas: [0.5, 0.999]
  fused: true                      # fused Adam kernels (same maths, faster)

# Speed switches (each chosen by measurement; see README "Performance").
precision: fp32        # fp32 | bf16 (autocast of the conv encoder)
channels_last: false
compile: false
