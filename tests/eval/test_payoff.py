"""worm_pipe.eval.payoff: drives optimised on three models, all scored on the true machine."""

import json

import pytest

from worm_env.config import load_machine, save_machine, to_dict
from worm_pipe.eval.payoff import main, payoff


@pytest.mark.slow
def test_payoff_scores_every_drive_on_the_true_machine():
    nominal = load_machine("round")
    true = nominal.with_values({"terms.bristle_compliance.stiffness": 3e4, "m1": 0.006})
    calibrated = true.with_values({"m1": 0.0059})
    out = payoff(nominal, calibrated, true, budget=64, seed=0)
    d = out["drives"]
    assert set(d) == {f"{kind}_on_{m}" for kind in ("optimised", "sine_tuned") for m in
                      ("nominal", "calibrated", "true")}
    # the drive optimised on the true machine is scored on the machine it was optimised on
    own = d["optimised_on_true"]
    assert own["reward_speed_on_true_m_s"] == pytest.approx(own["reward_speed_on_own_model_m_s"], rel=1e-9)
    for key in ("optimised_on_nominal", "optimised_on_calibrated"):
        num, den = d[key]["reward_speed_on_true_m_s"], own["reward_speed_on_true_m_s"]
        if num > 0 and den > 0:
            assert d[key]["fraction_of_ceiling"] == pytest.approx(num / den)
        else:  # a fraction of two speeds exists only where both are positive (worm_env.metrics.speed_ratio)
            assert d[key]["fraction_of_ceiling"] is None and "<= 0" in d[key]["fraction_of_ceiling_note"]


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["--dataset", str(tmp_path / "none"), "--calibrated", "x.yaml"]) == 2
    assert "is not a folder" in capsys.readouterr().err
    run = tmp_path / "ds"
    run.mkdir()
    (run / "r.json").write_text(json.dumps({"machine": to_dict(load_machine("round"))}))
    save_machine(load_machine("round"), tmp_path / "cal.yaml")
    assert main(["--dataset", str(run), "--calibrated", str(tmp_path / "cal.yaml")]) == 2
    assert "true_machine.yaml" in capsys.readouterr().err


def test_out_is_checked_before_any_optimisation(tmp_path, capsys):
    import time

    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "r.json").write_text(json.dumps({"machine": to_dict(load_machine("round"))}))
    save_machine(load_machine("round"), ds / "true_machine.yaml")
    save_machine(load_machine("round"), tmp_path / "cal.yaml")
    t0 = time.perf_counter()
    assert main(["--dataset", str(ds), "--calibrated", str(tmp_path / "cal.yaml"), "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err  # issue 10: --out checked up front, not after the work
    (tmp_path / "old.json").write_text("{}")
    assert main(["--dataset", str(ds), "--calibrated", str(tmp_path / "cal.yaml"),
                 "--out", str(tmp_path / "old.json")]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 30
    (ds / "r.json").write_bytes(b"\xff\xfe")
    assert main(["--dataset", str(ds), "--calibrated", str(tmp_path / "cal.yaml")]) == 2
    assert "not UTF-8" in capsys.readouterr().err
