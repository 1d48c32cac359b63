# SAC for WormPipe-v0 (rl-baselines3-zoo layout: one block per env id). Each waveform step is
# nearly a bandit (the state carries over little): gamma 0 (measured: 0.5 plateaued ~20 % lower).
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
  ent_coef: auto
  policy_kwargs:
    net_arch: [256, 256]
