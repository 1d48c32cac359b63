# TD3 for WormPipe-v0 (rl-baselines3-zoo layout). Gaussian action noise on the 16 knots; gamma 0
# as for SAC (each waveform step is nearly a bandit).
WormPipe-v0:
  policy: MlpPolicy
  n_envs: 4
  n_timesteps: 40000
  learning_rate: 0.001
  buffer_size: 100000
  learning_starts: 500
  batch_size: 256
  gamma: 0.0
  tau: 0.02
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.2
  policy_kwargs:
    net_arch: [256, 256]
