"""`worm-bench` smoke test: the JSON carries the contract's keys and batched runs match unbatched ones.

Speeds are measured by the benchmark and written in the README; they are never asserted here.
"""

import json

from worm_pipe.benchmarks.bench import main, run


def test_quick_run_has_the_contract_keys():
    out = run(quick=True, vec_env=False, scipy=False)
    for key in ("batched_substeps_per_s", "single_substeps_per_s", "compile_s", "table"):
        assert key in out
    assert {(r["batch"], r["dtype"]) for r in out["table"]} == {
        (b, d) for b in (1, 8) for d in ("float32", "float64")
    }
    for r in out["table"]:
        tol = 1e-4 if r["dtype"] == "float32" else 1e-10
        assert r["max_rel_diff_vs_unbatched"] < tol, r


def test_cli_prints_one_json_object(capsys):
    assert main(["--quick", "--json", "--no-vec-env", "--no-scipy"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["batched_substeps_per_s"] > 0


def test_bad_flag_is_one_line(capsys):
    assert main(["--quik"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unrecognized arguments" in err
