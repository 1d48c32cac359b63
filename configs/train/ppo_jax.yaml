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
# Then the minibatch (session 26, on the default env's compliant-bristle `round` machine, 100k steps):
# timesteps to 90 um/step on held-out seeds 10-13, and the final reward: batch 256 (SB3's) 32.8-39.9 k
# (mean 38.1 k), finals 91.7-97.6; batch 128 21.5-29.7 k (25.6 k), 98.2-99.1; batch 512 33.8-54.3 k;
# lin_0.007 22.5-34.8 k; lin_0.01 22.5-68.6 k; 5 epochs 28.7-48.1 k; log_std_init -1 28.7-49.2 k; clip 0.3
# 27.6-37.9 k; batch 128 with 5 epochs 28.7-34.8 k; batch 128 at lin_0.007 21.5-24.6 k but one final at
# 81.1 (it fell back). Checked on fresh seeds 14-17: batch 256 32.8-81.9 k (mean 52.2 k), batch 128
# 20.5-33.8 k (26.9 k), finals 91.9-98.6. SB3 itself gains nothing from 128 in wall-clock (seeds 10, 11:
# to 88 um/step 114.6 and 90.9 s, against 100.5 and 91.1 s at its 256; twice the torch steps an update).
WormPipe-v0:
  n_envs: 1024
  n_steps: 1
  n_epochs: 10
  batch_size: 128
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
