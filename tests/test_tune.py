"""motorbench tune (tune.py): recovers the closed-form optimum of a linear-quadratic problem; files; bad input."""

from pathlib import Path

import pandas as pd
import pytest
import yaml

from motorbench.errors import ConfigError, ParameterError
from motorbench.scenario import load_scenario
from motorbench.tune import Objective, Term, parse_free, tune, write_tuning

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def lq_scenario():
    # MPC_o with u* = 0, exact model, no noise, no load: the unconstrained receding-horizon plan with a 1 s preview
    # is (to its finite horizon) the LQ-optimal tracking policy of qy sum e^2 + qu sum u^2 over the run.
    return load_scenario(CONFIGS / "case2.yaml").select(["MPC_o"]).with_overrides({
        "measurement_noise.speed_std": 0.0, "load_torque.kind": "none", "load_torque.ar1": None, "duration": 8.0,
        "metrics.output": "true", "controllers.MPC_o.params.ustar": "zero", "controllers.MPC_o.params.qy": 1.0})


@pytest.mark.parametrize("qu_star", [1e-5, 1e-4])
def test_tuning_recovers_the_lq_optimal_input_weight(qu_star):
    s = lq_scenario()
    # sum_k e(k)^2 = N (nrmse * span)^2 (78)-(79) and sum_k u(k)^2 = ||u||_2^2 (82): the run's LQ cost
    w = (s.n_steps - 1) * 2.335**2
    objective = Objective.parse(f"nrmse^2*{w!r} + u_l2^2*{qu_star!r}")
    result = tune(scenarios=[s], label="MPC_o", free=[parse_free("controllers.MPC_o.params.qu=1e-7:1e-2")],
                  objective=objective, max_evaluations=40)
    assert result.values["controllers.MPC_o.params.qu"] == pytest.approx(qu_star, rel=0.03)
    assert result.objective == pytest.approx(result.history["objective"].min(), rel=1e-12)
    assert len(result.history) == result.evaluations


def test_objective_and_free_parsing():
    o = Objective.parse("iae + 0.05*du_l2 + nrmse^2*3")
    assert o.terms == (Term("iae"), Term("du_l2", 0.05), Term("nrmse", 3.0, 2.0))
    for bad in ("iae +", "2*", "iae*-1", "iae^0"):
        with pytest.raises(ParameterError, match="--objective"):
            Objective.parse(bad)
    p = parse_free("controllers.PID.params.kp=0.1:20")
    assert (p.key, p.low, p.high, p.log) == ("controllers.PID.params.kp", 0.1, 20.0, True)
    assert not parse_free("plant.mismatch.J_e=-0.3:0.3").log
    for bad in ("kp", "kp=1", "kp=2:1", "kp=a:b"):
        with pytest.raises(ParameterError, match="--free"):
            parse_free(bad)


def test_bad_keys_fail_before_simulating():
    s = lq_scenario()
    with pytest.raises((ConfigError, ParameterError), match="nope"):
        tune(scenarios=[s], label="MPC_o", free=[parse_free("controllers.MPC_o.params.nope=1:2")],
             objective=Objective.parse("iae"), max_evaluations=3)
    with pytest.raises(ConfigError, match="no controller labelled"):
        tune(scenarios=[s], label="PID", free=[parse_free("controllers.PID.params.kp=1:2")],
             objective=Objective.parse("iae"), max_evaluations=3)
    with pytest.raises(ParameterError, match="unknown metric"):
        tune(scenarios=[s], label="MPC_o", free=[parse_free("controllers.MPC_o.params.qu=1e-6:1e-4")],
             objective=Objective.parse("nope"), max_evaluations=2)


def test_files_and_the_best_yaml_is_a_runnable_variant(tmp_path):
    s = load_scenario(CONFIGS / "case2.yaml").with_overrides({"duration": 6.0})
    objective = Objective.parse("iae + 0.1*du_l2")
    free = [parse_free("controllers.PID.params.kp=0.001:1"), parse_free("controllers.PID.params.ki=0.1:10")]
    result = tune(scenarios=[s], label="PID", free=free, objective=objective, max_evaluations=8, seeds=[1, 2])
    folder = write_tuning(tmp_path / "t", result, [s], objective)
    history = pd.read_csv(folder / "history.csv")
    assert list(history.columns) == ["evaluation", "controllers.PID.params.kp", "controllers.PID.params.ki", "iae",
                                     "du_l2", "objective"]
    assert (folder / "history.png").stat().st_size > 0
    best = yaml.safe_load((folder / "best.yaml").read_text())
    assert best["overrides"] == pytest.approx(result.values)
    variant = tmp_path / "variant.yaml"
    variant.write_text(yaml.safe_dump(best))
    loaded = load_scenario(variant)
    assert loaded.name == "case2-tuned"
    pid = next(c for c in loaded.controllers if c.label == "PID")
    assert pid.params["kp"] == pytest.approx(result.values["controllers.PID.params.kp"])
    with pytest.raises(ConfigError, match="--force"):
        write_tuning(tmp_path / "t", result, [s], objective)


def test_tune_command(tmp_path):
    from typer.testing import CliRunner

    from motorbench.cli import app

    runner = CliRunner()
    config = str(CONFIGS / "small-24v.yaml")
    ok = runner.invoke(app, ["tune", config, "--label", "PID", "--free", "controllers.PID.params.kp=0.05:2",
                             "--objective", "iae + 0.005*du_l2", "--max-evaluations", "3", "--out", str(tmp_path)])
    assert ok.exit_code == 0, ok.output
    assert "controllers.PID.params.kp = " in ok.output
    assert sorted(p.name for p in (tmp_path / "small-24v-tune").iterdir()) == ["best.yaml", "history.csv",
                                                                               "history.png"]
    bad = runner.invoke(app, ["tune", config, "--label", "PID", "--free", "kp", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "--free" in bad.output and not (tmp_path / "x").exists()
