# WormPipe-v0 options for training on the default machine (keys are gym.make keywords;
# see the WormPipeEnv docstring). The `round` preset (compliant bristles derived from their geometry),
# nominal parameters, no randomisation.
machine: round
action_mode: waveform
n_knots: 16
frequency_hz: 500.0
freq_action: false
cycles_per_step: 4
samples_per_cycle: 64
max_episode_steps: 16
regress_weight: 1.0
energy_weight: 0.0
