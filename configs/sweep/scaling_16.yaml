# The README's scaling measurement: 16 independent trials (4 bristle counts x 4 front masses), each
# the best-tuned sine over the default 100 Hz - 4 kHz grid (58 evaluations of 0.1 s of drive).
# `python -m benchmarks.sweep_scaling --json` runs it with 1 and with 2 workers.
name: scaling_16
machine: round
grid:
  bristles.count: [2, 3, 4, 5]
  m1: [0.004, 0.005, 0.006, 0.007]
drive: {method: best_sine}
objective: {metric: reward_speed_m_s, mode: max}
resources: {cpu: 1}
