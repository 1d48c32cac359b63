# WormPipe-v0 options of the closed-loop study (python -m worm_pipe.benchmarks.closed_loop): the
# voltage mode at 5 kHz (10 commands per 500 Hz period; the amplifier's slew limit applies), a
# position sensor read every control step with 10 nm white noise, the 8 newest measured increments
# per block observed (1.6 ms). One policy for a family: friction levels +-20 % and compliant
# bristles from soft to stiff (N/m per bristle, log-uniform). Episodes of 0.1 s: the evaluator's
# 50 ms settling plus its 50 ms window. The command passes the voltage mode's command filter at the
# trusted band's top (band_limit: true, the default; worm_env.command_filter), so the policy cannot
# win by a vibration above the band.
machine: round
action_mode: voltage
control_rate_hz: 5000.0
position_history: 8
sensor_noise_m: 1.0e-8
max_episode_steps: 500
regress_weight: 1.0
band_limit: true
randomise:
  scale:
    bristles.static_fwd+bristles.kinetic_fwd: [0.8, 1.2]
    bristles.static_bwd+bristles.kinetic_bwd: [0.8, 1.2]
  log_uniform:
    terms.bristle_compliance.stiffness: [3000.0, 100000.0]
