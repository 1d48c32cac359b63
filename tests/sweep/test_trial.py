"""A point's identity and its routing: machine names, env options, drive options and hyperparameters."""

from __future__ import annotations

from worm_pipe.sweep.trial import INDEX_KEY, point_of, split_values, trial_key


def test_trial_key_is_stable_and_order_free():
    a = trial_key({"m1": 0.004, "bristles.count": 2}, 0)
    assert a == trial_key({"bristles.count": 2, "m1": 0.004}, 0)
    assert a != trial_key({"m1": 0.004, "bristles.count": 2}, 1)
    assert a != trial_key({"m1": 0.0041, "bristles.count": 2}, 0)
    import subprocess
    import sys

    code = "from worm_pipe.sweep.trial import trial_key; print(trial_key({'m1': 0.004, 'bristles.count': 2}, 0))"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert other == a  # another process (another hash seed) names the point the same: resume relies on it


def test_point_of_reads_the_seed_or_the_repeater_index():
    assert point_of({"m1": 0.004, "seed": 3}, [0]) == ({"m1": 0.004}, 3)
    assert point_of({"m1": 0.004, INDEX_KEY: 1}, [7, 11]) == ({"m1": 0.004}, 11)


def test_split_values_routes_each_name():
    machine, env, drive = split_values({"m1": 0.004, "front.static_bwd": 0.05, "env.frequency_hz": 400.0,
                                        "drive.timesteps": 800, "drive.hyperparams.learning_rate": 1e-3})
    assert machine == {"m1": 0.004, "front.static_bwd": 0.05}
    assert env == {"frequency_hz": 400.0}
    assert drive == {"timesteps": 800, "hyperparams": {"learning_rate": 1e-3}}
