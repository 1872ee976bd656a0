"""The command lines are built from the settings dataclasses: one definition per option."""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from fv_sb3.cli import (
    dataclass_from_namespace,
    field_docs,
    output_dir_problem,
    output_file_problem,
    settings_from,
)
from fv_sb3.study.jobs import AblationSettings
from fv_sb3.training.session import TrainConfig
from fv_sb3.tuning import TuneSettings

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {
    "experiments/train.py": TrainConfig,
    "experiments/ablation.py": AblationSettings,
    "hpo/tune_reward.py": TuneSettings,
}


def _script(rel: str):
    name = "cli_" + Path(rel).stem
    spec = importlib.util.spec_from_file_location(name, ROOT / rel)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses resolve the Args annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


def _actions(parser) -> dict[str, object]:
    return {a.dest: a for a in parser._actions}


@pytest.mark.parametrize("rel", list(SCRIPTS))
def test_shared_options_take_default_and_help_from_the_settings(rel):
    settings = SCRIPTS[rel]
    mod = _script(rel)
    assert issubclass(mod.Args, settings)
    actions = _actions(mod.build_parser())
    docs = field_docs(settings)
    own = {f.name for f in dataclasses.fields(mod.Args)} - {f.name for f in dataclasses.fields(settings)}
    flagged = [f for f in dataclasses.fields(settings) if f.name in actions and f.name not in vars(mod.Args).get("__annotations__", {})]
    assert len(flagged) >= 5, "the script should take most of its options from the settings"
    for f in flagged:
        a = actions[f.name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        assert a.default == default, f.name
        assert a.help.startswith(docs[f.name]), f.name
    assert own, "the script's own options"


@pytest.mark.parametrize("rel", list(SCRIPTS))
def test_parsed_command_line_gives_back_the_settings(rel):
    settings = SCRIPTS[rel]
    mod = _script(rel)
    ns = mod.build_parser().parse_args(["--env-steps", "1234"])
    args = dataclass_from_namespace(mod.Args, ns)
    got = settings_from(settings, args)
    assert isinstance(got, settings) and type(got) is settings
    assert got.env_steps == 1234
    defaults = settings()
    for f in dataclasses.fields(settings):
        if f.name not in ("env_steps", "out"):  # tune_reward's --out means "default folder of the study" when unset
            assert getattr(got, f.name) == getattr(defaults, f.name), f.name


def test_train_help_shows_the_training_options_first_and_the_env_options_behind_help_env(capsys):
    from fv_sb3.env import list_presets

    parser = _script("experiments/train.py").build_parser()
    text = parser.format_help()
    assert "--env.n_drones" not in text and "--help-env" in text
    assert text.index("--method") < text.index("--eval-freq") < text.index("--env-config")
    assert all(name in text for name in list_presets())  # --scenario's help names the presets
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["--help-env"])
    assert exc.value.code == 0 and "--env.n_drones" in capsys.readouterr().out
    assert parser.parse_args(["--env.n_drones", "8"]).env__n_drones == "8"  # listed or not, every flag works
    assert parser.parse_args(["--no-fast"]).fast is False and parser.parse_args(["--fast"]).fast is True
    assert parser.parse_args([]).fast is True


def test_the_docs_table_of_train_options_is_written_from_their_declarations():
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "options_table.py"), "--check"])
    assert result.returncode == 0, "docs/training.md's options table is stale: run python scripts/options_table.py"


@pytest.mark.parametrize(
    ("make", "kind", "problem"),
    [
        (lambda t: t / "new" / "folder", "dir", None),
        (lambda t: t, "dir", None),
        (lambda t: t / "file", "dir", "is a file, not a folder"),
        (lambda t: t / "file" / "sub", "dir", "lies under {t}/file, which is a file, not a folder"),
        (lambda t: t / "new" / "out.json", "file", None),
        (lambda t: t, "file", "is a folder, not a file"),
        (lambda t: t / "file" / "out.json", "file", "lies under {t}/file, which is a file, not a folder"),
    ],
    ids=["new-dir", "dir", "dir-is-file", "dir-under-file", "new-file", "file-is-dir", "file-under-file"],
)
def test_output_paths_are_checked_without_creating_anything(make, kind, problem, tmp_path):
    (tmp_path / "file").write_text("x")
    before = sorted(tmp_path.rglob("*"))
    check = output_dir_problem if kind == "dir" else output_file_problem
    got = check(make(tmp_path))
    assert got == (problem.format(t=tmp_path) if problem else None)
    assert sorted(tmp_path.rglob("*")) == before


def test_tiny_budgets_cap_every_budget_option_only_when_asked(monkeypatch):
    from fv_sb3.cli import TINY_CAPS, apply_tiny

    def args():
        return dataclasses.replace(AblationSettings(), episodes=10, heuristic_episodes=30, eval_freq=0)

    monkeypatch.delenv("FV_SB3_TINY", raising=False)
    assert apply_tiny(args()) == args()
    monkeypatch.setenv("FV_SB3_TINY", "1")
    tiny = apply_tiny(args())
    assert tiny.env_steps == TINY_CAPS["env_steps"] and tiny.n_envs == TINY_CAPS["n_envs"]  # unset: the cap
    assert tiny.episodes == tiny.heuristic_episodes == TINY_CAPS["episodes"]
    assert tiny.eval_freq == 0 and tiny.checkpoint_freq == TINY_CAPS["checkpoint_freq"]  # disabled stays disabled
    ns = apply_tiny(type("Ns", (), {"seeds": "3-7", "trials": 1, "fast": True})())
    assert (ns.seeds, ns.trials, ns.fast) == ("3", 1, True)  # a seed list keeps its first; smaller values stay
