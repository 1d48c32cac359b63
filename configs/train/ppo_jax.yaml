# The JAX PPO trainer (worm_pipe.agents.ppo_jax; rl-baselines3-zoo layout, keys = PPOConfig fields).
# PureJaxRL's shape: many envs, short rollouts (1024 x 1 = 1024 transitions per update, as SB3's
# 16 x 64), and a larger step size. Chosen by timesteps to the SB3 PPO's final reward on the default
# env (seed 0; README "The pure step and the JAX trainer", docs/rl_results.md): 64x16 at 3e-4 needed 63 k steps, 64x16 at
# 1e-3 43 k, 256x4 at 1e-3 41 k, 256x4 at 2e-3 29 k, 256x4 at 3e-3 33 k, 512x2 at 2e-3 31 k.
# Then by WALL-CLOCK to 88 um/step on held-out seeds 10-13, envs out of phase (session 8; the shape
# sets how many sequential physics sub-steps an update runs: 256x4 0.159 s per update, 512x2 0.117,
# 1024x1 0.100, 2048x1 0.203 for twice the transitions): 256x4 at 2e-3 9.79-13.27 s (mean 11.05),
# 1024x1 at 2e-3 6.79-9.25 (8.19), 1024x1 at 3e-3 6.23-8.04 (7.01). gamma 0.5 makes a one-step
# rollout's bootstrapped advantage a fair estimate.
# Then the step size's schedule (session 9, same seeds, 100k steps, a machine half as fast that day):
# a constant step size gets there fast and then falls back. Final reward (mean of the last 3 logs) and
# seconds to 90 um/step: 3e-3 91.0-96.6 (t90 11.1-18.2 s); 5e-3 77.9-95.8; 20 epochs 77.4-97.0;
# batch 128 83.8-96.9; lin_0.003 90.9-92.8 (t90 13.6-20.8); lin_0.005 92.7-98.0 (t90 10.8-15.2);
# 5e-3 falling to 5e-4 92.6-98.9 (t90 9.6-13.8). lin_0.005 is rl_zoo3's schedule (to 0 over the run),
# read as SB3's file reads it.
WormPipe-v0:
  n_envs: 1024
  n_steps: 1
  n_epochs: 10
  batch_size: 256
  learning_rate: lin_0.005
  gamma: 0.5
  gae_lambda: 0.9
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  net_arch: [64, 64]
  log_std_init: -0.5
  reward_scale: 0.01
