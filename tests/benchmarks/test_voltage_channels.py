"""`python -m worm_pipe.benchmarks.voltage_channels`: one row per channel and run length, the estimate
closer to the truth than the record on every noisy channel; bad sizes refused with exit 2."""

import re

from worm_pipe.benchmarks.voltage_channels import CHANNELS, main


def test_one_row_per_channel_and_the_estimate_beats_a_noisy_record(capsys):
    assert main(["--samples", "600", "--seeds", "0"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "600" in line]
    assert len(rows) == len(CHANNELS)
    for line in rows:
        name, _, record, estimate, worst, averaged = (c.strip() for c in line.strip("|").split("|"))
        assert float(worst) >= float(estimate) > 0.0 and re.fullmatch(r"\d+ of 6", averaged)
        if "noisy 0.03" in name:
            assert float(estimate) < 0.6 * float(record), line


def test_too_short_is_refused(capsys):
    assert main(["--samples", "50"]) == 2
    assert "--samples must be at least 100" in capsys.readouterr().err
