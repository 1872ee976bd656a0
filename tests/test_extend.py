"""Your own scenario, heuristic and learned method (docs/extend.md): every command of the page at tiny budgets, what
each leaves behind, and the refusals of bad files, bad specs and folders of other env options."""

from __future__ import annotations

import csv
import dataclasses
import importlib.metadata
import importlib.util
import json
import shlex
import sys
from pathlib import Path

import pytest
import torch as th
import yaml

from fv_sb3.env.scenario_file import load_scenario_file, overrides_hash, resolve_scenario
from fv_sb3.marl.method_spec import ENTRY_POINTS
from fv_sb3.marl.saved_models import load_model
from fv_sb3.study.grid import plan_grid, run_grid, run_job
from fv_sb3.study.jobs import AblationSettings, build_grid

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "extend.md"
TINY: dict[str, dict[str, str | None]] = {
    "experiments/ablation.py": {"--seeds": "0", "--env-steps": "64", "--episodes": "1", "--heuristic-episodes": "2",
                                "--eval-freq": "0", "--checkpoint-freq": "0", "--bootstrap-reps": "20",
                                "--generalization": "none", "--jobs": "0", "--no-figures": None, "--no-progress": None,
                                "--hyperparams": "tiny_ppo.yml"},
    "experiments/train.py": {"--env-steps": "64", "--n-envs": "2", "--eval-freq": "32", "--eval-episodes": "1",
                             "--checkpoint-freq": "32", "--hp": "n_steps=32", "--no-progress-bar": None},
    "--resume": {"--env-steps": "128", "--no-progress-bar": None},
    "experiments/evaluate.py": {"--episodes": "2"},
    "hpo/tune_reward.py": {"--trials": "1", "--env-steps": "64", "--n-evaluations": "1", "--eval-episodes": "1",
                           "--seeds-per-trial": "1", "--n-envs": "2", "--no-tensorboard": None},
    "hpo/compare_tuned.py": {"--env-steps": "64", "--episodes": "1"},
}
"""Per script, the options that shrink a documented command to seconds (a value replaces the page's, a flag is added);
``tiny_ppo.yml``: the built-in methods' rollouts made short (a method of your own reads its own YAML)."""
TINY_PPO = "default:\n  n_envs: 2\n  n_steps: 32\n  batch_size: 64\n  actor_net: [32]\n  critic_net: [32]\n"


def page_commands() -> list[str]:
    """The shell commands of docs/extend.md's ``bash`` blocks."""
    out, inside = [], False
    for line in PAGE.read_text().splitlines():
        if line.startswith("```"):
            inside = line.strip() == "```bash"
            continue
        if inside and line.strip():
            out.append(line.strip())
    return out


def tiny_argv(command: str) -> tuple[str, list[str]]:
    """A page command as (script, argv) at the tiny budget of :data:`TINY`."""
    words = shlex.split(command)
    assert words[:2] == ["PYTHONPATH=.", "python"], f"a command of the page runs from a clone: {command}"
    script, argv = words[2], words[3:]
    for flag, value in TINY["--resume" if "--resume" in argv else script].items():
        if flag in argv and value is not None:
            argv[argv.index(flag) + 1] = value
        elif flag not in argv:
            argv += [flag] if value is None else [flag, value]
    return script, argv


def _main(script: str):
    spec = importlib.util.spec_from_file_location(f"extend_{Path(script).stem}", ROOT / script)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve the Args annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod.main


def run(command: str) -> int:
    script, argv = tiny_argv(command)
    return _main(script)(argv)


def commands_with(*words: str) -> list[str]:
    found = [c for c in page_commands() if all(w in c for w in words)]
    assert found, f"docs/extend.md has no command with {words}"
    return found


@pytest.fixture
def clone(tmp_path, monkeypatch):
    """A folder standing for a clone's root: the examples at hand, ``runs/`` written there."""
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    (tmp_path / "tiny_ppo.yml").write_text(TINY_PPO)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(ROOT))
    return tmp_path


def test_every_command_of_the_page_is_run_by_a_test_here():
    mine = {c for w in (("--scenario", "busy_edge"), ("examples.heuristics",), ("examples.methods",), ("a2c_s0",),
                        ("--set",)) for c in commands_with(*w)}
    assert set(page_commands()) == mine
    for c in page_commands():
        assert tiny_argv(c)[0] in TINY


def test_the_scenario_file_reads_as_the_page_shows(tmp_path):
    shown = PAGE.read_text().split("```yaml\n", 1)[1].split("```", 1)[0]
    assert yaml.safe_load(shown) == yaml.safe_load((ROOT / "examples" / "busy_edge.yml").read_text())
    sc = load_scenario_file(ROOT / "examples" / "busy_edge.yml")
    assert (sc.name, sc.preset, sc.overrides) == ("busy_edge", "network_aware", {"n_drones": 3, "edge_busy_prob": 0.3})
    by_set = resolve_scenario("network_aware", sets=["edge_busy_prob=0.3"])
    assert by_set.name == f"network_aware-{overrides_hash({'edge_busy_prob': 0.3})}" == "network_aware-e07ca497"
    assert "network_aware-e07ca497" in PAGE.read_text()
    assert resolve_scenario("network_aware", sets=["edge_busy_prob=.30"]) == by_set  # coerced: one name per env
    assert not resolve_scenario("network_aware").custom
    (tmp_path / "same.yml").write_text("name: baseline\npreset: network_aware\n")  # no option changed: still a study of its own
    assert resolve_scenario(str(tmp_path / "same.yml")).custom and load_scenario_file(tmp_path / "same.yml").overrides == {}


def test_all_three_in_one_grid_then_a_file_of_other_options_is_refused(clone, capsys):
    (command,) = commands_with("--scenario examples/busy_edge.yml", "--methods mmde,examples.heuristics")
    assert run(command) == 0
    root = clone / "runs" / "extend" / "busy_edge"
    with (root / "network_aware" / "table3.csv").open() as f:
        rows = [r["method"] for r in csv.DictReader(f)]
    assert rows == ["mmde", "battery_aware", "mappo", "a2c"]  # the heuristic in the heuristics group, a2c learned
    recorded = yaml.safe_load((root / "scenario.yml").read_text())
    assert recorded["overrides"] == {"n_drones": 3, "edge_busy_prob": 0.3} and recorded["name"] == "busy_edge"
    a2c = json.loads((root / "network_aware" / "runs" / "a2c_s0" / "result.json").read_text())
    assert a2c["settings"]["env_overrides"] == {"n_drones": 3, "edge_busy_prob": 0.3}
    assert a2c["settings"]["method_spec"] == "examples.methods:a2c" and a2c["settings"]["hyperparams"]["n_steps"] == 16
    heuristic = json.loads((root / "network_aware" / "runs" / "battery_aware" / "result.json").read_text())
    assert heuristic["kpis"]["episodes"] == 2 and heuristic["kpis"]["seed"] == 42  # the heuristics' protocol
    # the same name with other options: refused before any work, naming the folders and both values
    edited = clone / "busy_edge.yml"
    edited.write_text((ROOT / "examples" / "busy_edge.yml").read_text().replace("0.3", "0.5"))
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        run(command.replace("examples/busy_edge.yml", str(edited)))
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "env_overrides.edge_busy_prob 0.3 (recorded) vs 0.5 (asked)" in err
    assert len(err.strip().splitlines()) == 3


def test_set_makes_a_study_named_by_its_overrides(clone):
    (command,) = commands_with("--set edge_busy_prob=0.3")
    assert run(command) == 0
    root = clone / "runs" / "extend" / "network_aware-e07ca497"
    assert (root / "network_aware" / "table3.md").is_file()
    assert yaml.safe_load((root / "scenario.yml").read_text())["overrides"] == {"edge_busy_prob": 0.3}
    assert not (clone / "runs" / "extend" / "network_aware").exists()


@pytest.mark.parametrize("command", [c for c in commands_with("examples.heuristics") if "--scenario" not in c]
                         + commands_with("--scenario examples/busy_edge.yml", "evaluate.py"))
def test_heuristic_and_scenario_evaluations_run(command, clone):
    assert run(command) == 0


def test_a_learned_method_trains_resumes_exactly_evaluates_and_takes_a_row(clone, capsys):
    train, resume, evaluate, grid = (commands_with("a2c_s0", "--method examples.methods:a2c")[0],
                                     commands_with("a2c_s0", "--resume")[0], commands_with("a2c_s0", "evaluate.py")[0],
                                     commands_with("ablation.py", "--methods mappo,examples.methods:a2c")[0])
    assert run(train) == 0 and run(resume) == 0
    run_dir = clone / "runs" / "extend" / "a2c_s0"
    assert json.loads((run_dir / "result.json").read_text())["env_steps"] == 128
    straight = train.replace("a2c_s0", "a2c_straight")  # the same run, never stopped
    script, argv = tiny_argv(straight)
    argv[argv.index("--env-steps") + 1] = "128"
    assert _main(script)(argv) == 0
    a, b = (load_model(clone / "runs" / "extend" / d / "final_model.zip") for d in ("a2c_s0", "a2c_straight"))
    assert type(a).__name__ == "A2C" and a.fv_method == "examples.methods:a2c"
    assert all(th.equal(x, y) for x, y in zip(a.policy.state_dict().values(), b.policy.state_dict().values(), strict=True))
    assert (run_dir / "eval.csv").read_text().splitlines()[1:] == \
        (clone / "runs" / "extend" / "a2c_straight" / "eval.csv").read_text().splitlines()[1:]
    assert run(evaluate) == 0
    assert run(grid) == 0
    with (clone / "runs" / "extend" / "network_aware" / "table3.csv").open() as f:
        assert [r["method"] for r in csv.DictReader(f)] == ["mappo", "a2c"]


def test_training_on_a_scenario_file_records_its_options(clone):
    (command,) = commands_with("train.py", "--scenario examples/busy_edge.yml")
    assert run(command) == 0
    cfg = yaml.safe_load((clone / "runs" / "extend" / "mappo_busy_edge" / "config.yml").read_text())["train"]
    assert cfg["scenario"] == "network_aware" and cfg["env_overrides"] == {"n_drones": 3, "edge_busy_prob": 0.3}


def test_tuning_and_the_comparison_on_a_scenario_file_then_other_options_are_refused(clone, capsys):
    (tune,) = commands_with("tune_reward.py")
    (compare,) = commands_with("compare_tuned.py")
    assert run(tune) == 0
    out = clone / "runs" / "extend" / "hpo"
    assert (out / "best.yaml").is_file() and "edge_busy_prob" in (out / "summary.md").read_text()
    assert run(compare) == 0
    info = json.loads((out / "comparison.json").read_text())["info"]
    assert info["scenario"]["name"] == "busy_edge" and info["scenario"]["overrides"]["n_drones"] == 3
    cfg = yaml.safe_load((out / "final" / "default" / "seed_0" / "config.yml").read_text())["train"]
    assert cfg["env_overrides"] == {"n_drones": 3, "edge_busy_prob": 0.3}
    for command, message in ((compare, "holds a run of scenario network_aware with env options"),
                             (tune + " --study-name mappo_busy_edge_reward_v3_quick", "holds trials of the env options")):
        capsys.readouterr()
        with pytest.raises(SystemExit) as exc:
            run(command + " --set edge_busy_prob=0.5")
        err = capsys.readouterr().err
        assert exc.value.code == 2 and message in err, err


BAD_FILES = [
    ("name: s\nn_drones: 6\n", "no preset: key; allowed: preset: one of network_aware"),
    ("name: s\npreset: moon\n", "preset='moon' is not allowed; allowed: network_aware"),
    ("preset: easy\n", "no name: key"),
    ("name: easy\npreset: easy\n", "name='easy' is not allowed"),
    ("name: s\npreset: easy\nedge_busy_prb: 0.3\n", "line 3: unknown option 'edge_busy_prb'. Did you mean edge_busy_prob"),
    ("name: s\npreset: easy\nrepairs:\n  edge_busy_prob: 3\n", "line 4: edge_busy_prob=3.0 is not allowed; allowed: a probability"),
    ("name: s\npreset: easy\nw_latency: 0.9\n", "w_latency + w_energy"),
]


SCRIPTS = ["experiments/ablation.py", "experiments/train.py", "experiments/evaluate.py", "hpo/tune_reward.py",
           "hpo/compare_tuned.py"]


@pytest.mark.parametrize(("script", "text", "message"),
                         [(SCRIPTS[0], t, m) for t, m in BAD_FILES] + [(s, *BAD_FILES[5]) for s in SCRIPTS[1:]])
def test_a_bad_scenario_file_stops_every_script_before_any_work(script, text, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.yml").write_text(text)
    (tmp_path / "best.yaml").write_text("method: mappo\ndefault: {}\n")
    extra = {"experiments/ablation.py": ["--out", "o"], "experiments/train.py": ["--run-dir", "o"],
             "experiments/evaluate.py": [], "hpo/tune_reward.py": ["--out", "o"],
             "hpo/compare_tuned.py": ["--study-dir", ".", "--out", "o"]}[script]
    with pytest.raises(SystemExit) as exc:
        _main(script)(["--scenario", "s.yml", *extra])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "scenario file 's.yml'" in err and message in err, err
    assert len(err.strip().splitlines()) == 3 and not (tmp_path / "o").exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["--methods", "examples.methods:nope"], "'examples.methods' has no attribute 'nope'"),
    (["--methods", "examples.nowhere:a2c"], "module 'examples.nowhere' not found"),
    (["--methods", "mmde,examples.heuristics:BatteryAware,examples.heuristics:BatteryAware"], None),
    (["--set", "edge_busy_prob=2"], "--set: edge_busy_prob=2.0 is not allowed; allowed: a probability in [0, 1]"),
    (["--set", "edge_busy_prb=2"], "unknown option 'edge_busy_prb'"),
    (["--scenario", "examples/busy_edge.yml", "--fleet-sizes", "4,8"], "scenario 'busy_edge' sets n_drones=3"),
])
def test_bad_methods_and_overrides_are_refused_by_the_grid(argv, message, clone, capsys):
    main = _main("experiments/ablation.py")
    if message is None:  # a spec given twice is one row: planning succeeds (--report-only of an empty folder refuses)
        with pytest.raises(SystemExit):
            main([*argv, "--report-only", "--out", "o"])
        assert "holds no results" in capsys.readouterr().err
        return
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", "o"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err, err
    assert not (clone / "o").exists()


@pytest.mark.parametrize(("method", "message"), [
    ("examples.heuristics:BatteryAware", "is not a learned method's factory"),
    ("examples.methods:nope", "has no attribute 'nope'"),
    ("a2c", "method='a2c' is not allowed"),
])
def test_a_bad_method_spec_stops_training_before_any_work(method, message, clone, capsys):
    with pytest.raises(SystemExit) as exc:
        _main("experiments/train.py")(["--method", method, "--run-dir", "o"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err, err
    assert not (clone / "o" / "config.yml").exists()


def test_the_pages_error_message_is_the_one_printed(tmp_path, monkeypatch, capsys):
    shown = PAGE.read_text().split("```text\n", 1)[1].split("\n```", 1)[0]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "my_scenario.yml").write_text("name: my_scenario\npreset: network_aware\nrepairs:\n  edge_busy_prob: 3\n")
    with pytest.raises(SystemExit):
        _main("experiments/ablation.py")(["--scenario", "my_scenario.yml", "--out", "o"])
    line = capsys.readouterr().err.splitlines()[1]  # in-process the program is pytest's, not ablation.py
    assert line.split(": error: ", 1)[1] == shown.split(": error: ", 1)[1] and shown.startswith("ablation.py: error: ")


def test_an_unfinished_job_of_a_method_of_your_own_continues_only_with_its_env_options(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))
    st = AblationSettings(env_steps=32, episodes=1, eval_freq=0, checkpoint_freq=0, n_envs=2,
                          custom_methods={"a2c": "examples.methods:a2c"}, env_overrides={"edge_busy_prob": 0.3})
    jobs = build_grid(tmp_path, ["network_aware"], ["a2c"], [0], custom=["a2c"])
    assert [j.kind for j in jobs] == ["train"]
    assert run_job(jobs[0], st)["status"] == "finished"
    (Path(jobs[0].folder) / "result.json").unlink()  # stopped after training, before its result
    plan = plan_grid(jobs, st)
    assert not plan.mismatched and [j.key for j in plan.todo] == [jobs[0].key]
    other = plan_grid(jobs, dataclasses.replace(st, env_overrides={"edge_busy_prob": 0.5}))
    assert other.mismatched[jobs[0].key] == [("env_overrides.edge_busy_prob", 0.3, 0.5)]
    rep = run_grid(jobs, st, n_jobs=0, progress=False, plan=plan)
    assert rep.finished == [jobs[0].key] and (Path(jobs[0].folder) / "result.json").is_file()


def test_an_installed_method_is_named_by_its_entry_point(clone, monkeypatch, capsys):
    original = importlib.metadata.entry_points

    def entry_points(**kw):
        if kw.get("group") == ENTRY_POINTS:
            return [importlib.metadata.EntryPoint("a2c_installed", "examples.methods:a2c", ENTRY_POINTS)]
        return original(**kw)

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    argv = ["--method", "a2c_installed", "--env-steps", "32", "--n-envs", "2", "--eval-freq", "0", "--run-dir", "r",
            "--no-progress-bar"]
    assert _main("experiments/train.py")(argv) == 0
    assert yaml.safe_load((clone / "r" / "config.yml").read_text())["train"]["method"] == "examples.methods:a2c"
    with pytest.raises(SystemExit):  # planned and checked: the row a2c; an empty folder has nothing to report
        _main("experiments/ablation.py")(["--methods", "mmde,a2c_installed", "--report-only", "--out", "o"])
    assert "holds no results" in capsys.readouterr().err
