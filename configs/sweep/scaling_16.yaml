# The README's scaling measurement: 16 independent trials (4 bristle counts x 4 front masses), each
# a trajectory optimum (CMA-ES over 16 knots at 400 Hz, 1280 evaluations: about 5 s on a free core).
# 400 Hz lies inside every point's trusted band (the lowest, 2 bristles on 5 g blocks, ends at 428 Hz;
# a fixed frequency outside it would fail the trial); the cost per trial does not depend on the frequency.
# `python -m worm_pipe.benchmarks.sweep_scaling --json` runs it with 1 and with 2 workers.
name: scaling_16
machine: round
grid:
  bristles.count: [2, 3, 4, 5]
  m1: [0.004, 0.005, 0.006, 0.007]
env: {frequency_hz: 400.0}
drive: {method: trajopt, popsize: 32, first_budget: 1280, max_budget: 1280}
objective: {metric: reward_speed_m_s, mode: max}
resources: {cpu: 1}
