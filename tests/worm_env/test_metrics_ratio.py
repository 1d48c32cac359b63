"""worm_env.metrics.speed_ratio: a ratio only where both speeds are positive."""

import math

import pytest

from worm_env.metrics import Ratio, speed_ratio


def test_negative_over_negative_gives_no_ratio():
    r = speed_ratio(-20.67e-3, -18.45e-3)  # the case: it used to print as 1.12x, a "win"
    assert r.value is None
    assert "both speeds <= 0" in r.why and "-20.67" in r.why
    assert str(r).startswith("n/a (") and "1.12" not in str(r)


@pytest.mark.parametrize("num, den, who", [(1e-3, -2e-3, "reference"), (-1e-3, 2e-3, "drive"),
                                           (0.0, 2e-3, "drive"), (1e-3, 0.0, "reference")])
def test_one_non_positive_speed_gives_no_ratio(num, den, who):
    r = speed_ratio(num, den)
    assert r.value is None and f"the {who}'s speed <= 0" in r.why


def test_non_finite_gives_no_ratio():
    assert speed_ratio(math.nan, 1.0).value is None and speed_ratio(1.0, math.inf).value is None


def test_positive_pair_is_the_plain_ratio():
    r = speed_ratio(30.0e-3, 12.0e-3)
    assert r.value == pytest.approx(2.5) and r.why == "" and str(r) == "2.50x"
    assert str(Ratio(None, "why")) == "n/a (why)"
