# PPO for WormPipe-v0 (rl-baselines3-zoo layout). Observations and rewards are normalised.
WormPipe-v0:
  policy: MlpPolicy
  n_envs: 16
  n_timesteps: 400000
  normalize: true
  n_steps: 64
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.5
  gae_lambda: 0.9
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -0.5
