"""eval.payoff: drives optimised on three models, all scored on the true machine."""

import json

import pytest

from eval.payoff import main, payoff
from worm_env.config import load_machine, save_machine, to_dict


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
        assert d[key]["fraction_of_ceiling"] == pytest.approx(
            d[key]["reward_speed_on_true_m_s"] / own["reward_speed_on_true_m_s"])


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["--dataset", str(tmp_path / "none"), "--calibrated", "x.yaml"]) == 2
    assert "is not a folder" in capsys.readouterr().err
    run = tmp_path / "ds"
    run.mkdir()
    (run / "r.json").write_text(json.dumps({"machine": to_dict(load_machine("round"))}))
    save_machine(load_machine("round"), tmp_path / "cal.yaml")
    assert main(["--dataset", str(run), "--calibrated", str(tmp_path / "cal.yaml")]) == 2
    assert "true_machine.yaml" in capsys.readouterr().err
