"""Configuration rows of the ablation: ``--methods FILE.yml`` trains the file's method with its hyperparameters
and env overrides as its own row ``<method>+<stem>``, beside the method's own row, and ``--report-only``
rebuilds it from the record."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from tuning_fakes import load_script

from fv_sb3.analysis.names import display_name
from fv_sb3.study.grid import plan_grid, training_settings
from fv_sb3.study.jobs import AblationSettings, base_method, build_grid, config_row

CONFIG = """\
method: mappo
default:
  n_steps: 64
  ent_coef: 0.005
env_overrides:
  battery_coef: 1.5
"""



def _rows(path: Path) -> dict[str, dict[str, str]]:
    with path.open() as f:
        return {r["method"]: r for r in csv.DictReader(f)}


def test_a_configuration_is_its_own_row_with_its_file_settings(tmp_path):
    cfg = tmp_path / "lean_battery.yml"
    cfg.write_text(CONFIG)
    row = config_row(cfg)
    assert row == "mappo+lean_battery" and base_method(row) == "mappo" and base_method("ippo") == "ippo"
    assert display_name(row) == "MARL (FieldVision, MAPPO) [lean_battery]"
    st = AblationSettings(configs={row: str(cfg)})
    own, tuned = training_settings("mappo", "network_aware", st), training_settings(row, "network_aware", st)
    assert own["hyperparams"]["n_steps"] == 128 and tuned["hyperparams"]["n_steps"] == 64
    assert own["env_overrides"] == {} and tuned["env_overrides"] == {"battery_coef": 1.5}
    assert tuned["hyperparams_file"] == str(cfg)
    folders = {j.folder for j in build_grid(tmp_path, ["network_aware"], ["mappo", row], [0])}
    assert folders == {str(tmp_path / "network_aware" / "runs" / n) for n in ("mappo_s0", "mappo+lean_battery_s0")}
    with pytest.raises(ValueError, match="give its YAML file in --methods"):
        training_settings(row, "network_aware", AblationSettings())


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("default:\n  n_steps: 64\n", "method: None is not allowed; allowed: mappo, ippo"),
        ("method: sac\ndefault: {}\n", "method: 'sac' is not allowed"),
        ("method: mappo\ndefault:\n  n_step: 64\n", "unknown hyperparameter 'n_step'"),
        ("method: [mappo\n", "malformed YAML"),
    ],
)
def test_a_bad_configuration_file_is_refused_naming_it(text, message, tmp_path, capsys):
    cfg = tmp_path / "bad.yml"
    cfg.write_text(text)
    with pytest.raises(SystemExit) as exc:
        load_script("experiments/ablation.py").main(["--methods", f"mappo,{cfg}", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and str(cfg) in err
    assert not (tmp_path / "o").exists()


def test_a_configuration_row_trains_beside_its_method_and_rebuilds_from_the_record(tmp_path):
    cfg = tmp_path / "lean_battery.yml"
    cfg.write_text(CONFIG)
    out = tmp_path / "r"
    common = ["--quick", "--seeds", "0", "--generalization", "easy", "--no-figures", "--no-progress", "--out", str(out)]
    mod = load_script("experiments/ablation.py")
    assert mod.main(["--methods", f"onboard,mappo,{cfg}", "--jobs", "0", *common]) == 0
    root = out / "network_aware"
    rows = _rows(root / "table3.csv")
    assert list(rows) == ["onboard", "mappo", "mappo+lean_battery"]
    result = json.loads((root / "runs" / "mappo+lean_battery_s0" / "result.json").read_text())
    assert result["settings"]["env_overrides"] == {"battery_coef": 1.5}
    assert result["settings"]["hyperparams"]["n_steps"] == 64 and result["settings"]["method"] == "mappo+lean_battery"
    assert rows["mappo"]["episode_reward_mean"] != rows["mappo+lean_battery"]["episode_reward_mean"]
    assert "MARL (FieldVision, MAPPO) [lean_battery] `mappo+lean_battery`" in (root / "table3.md").read_text()
    assert {("mappo+lean_battery", "easy"), ("mappo", "easy")} <= {
        (r["method"], r["eval_scenario"]) for r in csv.DictReader((root / "generalization.csv").open())}
    config_run = root / "runs" / "mappo+lean_battery_s0"
    (config_run / "result.json").unlink()  # an interrupted configuration run resumes, it is not another method's
    plan = plan_grid(build_grid(out, ["network_aware"], ["mappo+lean_battery"], [0]), AblationSettings(
        env_steps=2048, episodes=3, heuristic_episodes=5, eval_freq=1024, checkpoint_freq=1024, configs={"mappo+lean_battery": str(cfg)}))
    assert plan.mismatched == {} and [j.folder for j in plan.todo] == [str(config_run)]
    assert mod.main(["--methods", f"onboard,mappo,{cfg}", "--jobs", "0", *common]) == 0
    before = (root / "table3.csv").read_text()
    (root / "table3.csv").unlink()
    assert mod.main(["--report-only", *common]) == 0  # the row's file comes from its recorded settings
    assert (root / "table3.csv").read_text() == before
