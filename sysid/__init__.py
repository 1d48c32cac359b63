"""System identification; float64 throughout, so importing it turns JAX's x64 mode on (worm_env.precision)."""
from worm_env.precision import enable_float64_process

enable_float64_process()
