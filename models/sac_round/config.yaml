algo: sac
seed: 0
timesteps: 40000
n_envs: 4
env:
  machine: seed
  action_mode: waveform
  n_knots: 16
  frequency_hz: 500.0
  freq_action: false
  freq_bounds: trusted
  allow_untrusted_freq: false
  band_limit: true
  cycles_per_step: 4
  samples_per_cycle: 64
  control_rate_hz: 20000.0
  max_episode_steps: 16
  regress_weight: 1.0
  energy_weight: 0.0
  randomise: null
  position_history: 0
  sensor_noise_m: 0.0
  max_dt: 5.0e-07
  dtype: float32
  render_mode: null
hyperparams:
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
    net_arch:
    - 256
    - 256
    use_sde: false
