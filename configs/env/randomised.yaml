# Domain randomisation per episode: friction levels +-20 %, masses +-10 % (the robustness check's
# perturbations), and compliant bristles with a stiffness drawn log-uniformly from soft to stiff
# (N/m per bristle; very stiff ~ rigid). Same drive as default.yaml.
machine: round
action_mode: waveform
n_knots: 16
frequency_hz: 500.0
freq_action: false
cycles_per_step: 4
samples_per_cycle: 64
max_episode_steps: 16
regress_weight: 1.0
randomise:
  scale:
    m1: [0.9, 1.1]
    m2: [0.9, 1.1]
    bristles.static_fwd+bristles.kinetic_fwd: [0.8, 1.2]   # one factor per pair keeps kinetic <= static
    bristles.static_bwd+bristles.kinetic_bwd: [0.8, 1.2]
  log_uniform:
    terms.bristle_compliance.stiffness: [3000.0, 100000.0]
