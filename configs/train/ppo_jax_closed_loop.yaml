# JAX PPO for the closed-loop study (voltage mode, configs/env/closed_loop.yaml). A control step is
# 0.2 ms, so the discount looks ~100 steps (20 ms, ten 500 Hz periods) ahead, not 2 as in the
# waveform mode; rewards are um per step (~1), so they are not scaled down.
WormPipe-v0:
  n_envs: 128
  n_steps: 32
  n_epochs: 10
  batch_size: 1024
  learning_rate: 0.001
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  net_arch: [64, 64]
  log_std_init: 0.0
  reward_scale: 1.0
