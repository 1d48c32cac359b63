# The JAX PPO trainer (worm_pipe.agents.ppo_jax; rl-baselines3-zoo layout, keys = PPOConfig fields).
# PureJaxRL's shape: many envs, short rollouts (256 x 4 = 1024 transitions per update, as SB3's
# 16 x 64), and a larger step size. Chosen by timesteps to the SB3 PPO's final reward on the default
# env (seed 0; README "Pure step and the JAX trainer"): 64x16 at 3e-4 needed 63 k steps, 64x16 at
# 1e-3 43 k, 256x4 at 1e-3 41 k, 256x4 at 2e-3 29 k, 256x4 at 3e-3 33 k, 512x2 at 2e-3 31 k.
WormPipe-v0:
  n_envs: 256
  n_steps: 4
  n_epochs: 10
  batch_size: 256
  learning_rate: 0.002
  gamma: 0.5
  gae_lambda: 0.9
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  net_arch: [64, 64]
  log_std_init: -0.5
  reward_scale: 0.01
