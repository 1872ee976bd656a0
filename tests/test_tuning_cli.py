"""hpo/tune_reward.py's command line: option checks, --quick presets, short usage, --storage, default study."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import preloaded
import pytest
from tuning_fakes import FakeObjective, load_script

from fv_sb3 import tuning

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "hpo" / "tune_reward.py"
tune_reward = load_script("hpo/tune_reward.py")


@pytest.fixture
def no_process_setup(monkeypatch):
    """main() in this process: keep the test process's allocator and torch threads as they are."""
    monkeypatch.setattr(tuning, "setup_process", lambda **kw: None)


def _main_error(argv: list[str], capsys) -> str:
    """The error main(argv) exits with (status 2), before any work."""
    with pytest.raises(SystemExit) as exc:
        tune_reward.main(argv, objective_factory=FakeObjective)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("flags,needle", [
    (["--sampler", "grid"], "--sampler 'grid' is not allowed; allowed: tpe, random, cmaes"),
    (["--objective", "speed"], "--objective 'speed'"),
    (["--multi-objective", "--pruner", "median"], "none with --multi-objective"),
    (["--trials", "0"], "--trials 0"),
])
def test_bad_options_are_rejected_before_any_work(tmp_path, capsys, no_process_setup, flags, needle):
    assert needle in _main_error([*flags, "--out", str(tmp_path / "o")], capsys)
    assert not (tmp_path / "o").exists()


# ---- --quick ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(tune_reward.QUICK))
@pytest.mark.parametrize("value", ["default", "other"])
def test_an_option_given_explicitly_beats_the_quick_preset(name, value):
    default = getattr(tuning.TuneSettings(), name) or 8  # n_envs: None means the method's YAML (8)
    given = default if value == "default" else tune_reward.QUICK[name] + 1
    flag = "--" + name.replace("_", "-")
    for argv in (["--quick", flag, str(given)], [flag, str(given), "--quick"]):
        _, args = tune_reward.parse(argv)
        assert getattr(args, name) == given, argv
        for other, preset in tune_reward.QUICK.items():  # the others still take the preset
            if other != name:
                assert getattr(args, other) == preset, (argv, other)


def test_quick_alone_sets_every_preset_and_without_it_none_applies():
    _, quick = tune_reward.parse(["--quick"])
    _, plain = tune_reward.parse([])
    for name, preset in tune_reward.QUICK.items():
        assert getattr(quick, name) == preset
        assert getattr(plain, name) == getattr(tuning.TuneSettings(), name)


# ---- short usage -----------------------------------------------------------------------------------


def test_a_mistyped_option_prints_one_error_line_and_a_short_usage():
    r = preloaded.run([sys.executable, str(SCRIPT), "--trails", "5"], timeout=120, cwd=ROOT)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) <= 6, r.stderr
    assert any("unrecognized arguments: --trails" in line for line in lines)
    assert r.stdout == ""


@pytest.mark.parametrize("rel", ["hpo/tune_reward.py", "hpo/compare_tuned.py"])
def test_help_speaks_of_the_product_only(rel):
    text = load_script(rel).build_parser().format_help().lower()
    assert "issue" not in text
    assert "--out" in text


# ---- --storage -------------------------------------------------------------------------------------


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when the block ends: nothing listens there


def _bad_storages(tmp: Path) -> dict[str, tuple[str, str]]:
    (tmp / "file.txt").write_text("not a folder")
    return {
        "unknown scheme": ("redis://localhost/0", "unknown scheme 'redis'"),
        "not a URL": ("study.db", "is not a URL"),
        "in memory": ("sqlite:///:memory:", "in-memory"),
        "under a regular file": (f"sqlite:///{tmp / 'file.txt' / 'sub' / 'study.db'}", "a regular file"),
        "folder cannot be created": ("sqlite:////proc/fv_sb3_no_such/study.db", "cannot be created"),
        "a folder": (f"sqlite:///{tmp}", "names a folder"),
        "postgres port closed": (f"postgresql://fv:secret@127.0.0.1:{_closed_port()}/db", ""),
        "postgres host unknown": ("postgresql://fv:secret@no-such-host.invalid:5432/db", ""),
    }


@pytest.mark.parametrize("case", list(_bad_storages(Path("/tmp")).keys()))
def test_a_bad_storage_url_is_rejected_in_one_line_before_any_work(tmp_path, capsys, no_process_setup, case):
    url, needle = _bad_storages(tmp_path)[case]
    err = _main_error(["--storage", url, "--out", str(tmp_path / "o"), "--trials", "1"], capsys)
    lines = err.strip().splitlines()
    msg = next(line for line in lines if "error:" in line)
    assert "--storage " in msg and "allowed: " in msg and needle in msg, err
    assert tuning.shown_url(url) in msg and "secret" not in err  # the value, its password hidden
    assert len(lines) <= 6
    assert not (tmp_path / "o").exists()  # nothing started


def test_a_bad_storage_url_exits_2_without_a_traceback_from_the_command_line(tmp_path):
    r = preloaded.run([sys.executable, str(SCRIPT), "--storage", "redis://localhost/0", "--out", str(tmp_path / "o")],
                       timeout=120, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--storage 'redis://localhost/0'" in r.stderr and len(r.stderr.strip().splitlines()) <= 6


def test_an_out_under_a_regular_file_is_rejected(tmp_path, capsys, no_process_setup):
    (tmp_path / "file.txt").write_text("")
    assert "--out " in _main_error(["--out", str(tmp_path / "file.txt" / "o")], capsys)


# ---- the default study -----------------------------------------------------------------------------


COMMITTED = sorted(p.name for p in (ROOT / "reports" / "hpo").iterdir() if p.is_dir())


@pytest.mark.parametrize("argv", [[], ["--multi-objective"], ["--quick"],
                                  *[["--objective", o] for o in tuning.OBJECTIVES]])
def test_the_default_study_is_a_new_one_outside_the_committed_record(argv):
    _, args = tune_reward.parse(argv)
    name, out = tune_reward.study_and_out(args)
    assert COMMITTED and name not in COMMITTED
    assert out == ROOT / "runs" / "hpo" / name
    ignored = subprocess.run(["git", "check-ignore", "-q", str(out / "summary.md")], cwd=ROOT)
    assert ignored.returncode == 0, f"{out} should be ignored by git"


def test_a_run_without_out_writes_into_runs(tmp_path, monkeypatch, no_process_setup):
    monkeypatch.setattr(tune_reward, "ROOT", tmp_path)
    assert tune_reward.main(["--trials", "2", "--no-tensorboard"], objective_factory=FakeObjective) == 0
    out = tmp_path / "runs" / "hpo" / "mappo_network_aware_reward_v3"
    for name in ("study.db", "summary.md", "best.yaml", "trials.csv", "invocations.json"):
        assert (out / name).exists(), name
    assert [p.name for p in tmp_path.iterdir()] == ["runs"]
    assert "`mappo_network_aware_reward_v3`" in (out / "summary.md").read_text()
