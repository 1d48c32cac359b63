"""Worm-pipe lab: JAX model of the bristled in-pipe machine and its Gymnasium environment.

Importing the package has no side effects on JAX (float64 is chosen per call, see
`worm_env.precision`) and imports neither Gymnasium nor SB3 nor torch.

Registration of `WormPipe-v0` and `WormPipeVoltage-v0` (`worm_env.registration`; Gymnasium 1.4 has no
plugin entry points): `worm_env.env` always registers them, and `import worm_env` registers them when
Gymnasium is already imported. So
`import gymnasium as gym; import worm_env; gym.make("WormPipe-v0")`, `gym.make("worm_env.env:WormPipe-v0")`
and rl_zoo3's `--gym-packages worm_env` (which imports Gymnasium first) all work. `gym.make("worm_env:...")`
works only where `worm_env` was not imported before Gymnasium: Gymnasium's import of an already loaded
module runs nothing.
"""

import sys

if "gymnasium" in sys.modules:
    from worm_env.registration import register_envs

    register_envs()
