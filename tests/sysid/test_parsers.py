"""``worm-sysid --help`` parses without importing JAX (the parsers are argparse only)."""

from __future__ import annotations

import subprocess
import sys


def test_help_imports_no_jax():
    code = (
        "import sys; from worm_pipe.sysid.cli import main\n"
        "try:\n    main(['identify', '--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
        "assert 'jax' not in sys.modules and 'scipy' not in sys.modules, sorted(sys.modules)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "calibrated_uncertainty.yaml" in p.stdout
