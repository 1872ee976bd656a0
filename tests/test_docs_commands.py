"""Every shell command of README.md and docs/*.md runs, as written, with tiny budgets (``FV_SB3_TINY=1``).

How (docs/README.md, "The docs' commands are tested"):

- The commands are the lines of the ``bash`` / ``sh`` fenced blocks that start with a program of
  :data:`PROGRAMS` (after ``VAR=value`` assignments); a ``\\`` continues a line, ``#`` starts a comment.
- They run in the docs' order (README.md first, then docs/*.md by name) in one copy of the repository,
  so a command using a file an earlier command makes finds it, and a command using a path no earlier
  command makes fails, as it would for a reader. Commands that share no path run two at a time.
- ``FV_SB3_TINY=1`` (:func:`fv_sb3.cli.apply_tiny`) caps every budget: env steps, env copies, episodes,
  seeds, trials, bootstrap replications, the benchmarks' repeats.
- The default suite runs every command, each in a forked child of an interpreter that has
  imported the libraries once (``tests/preloaded.py``: the script runs as ``python SCRIPT`` would, minus the
  imports); the slow test (``pytest -m slow``, ``make test-slow``) runs them all again, each in
  a fresh ``python`` process. A command needing a fresh interpreter (the portable math mode) is one in both.
- Not run: a block preceded by ``<!-- docs-test: skip REASON -->`` (a cluster, a batch script), and the
  lines of :data:`SKIP`, each with its reason. ``make`` targets are dry-run (``make -n``: they set up
  ``.venv``; the commands they run are documented and run on their own); ``pip install`` lines are
  checked for their extras in pyproject.toml; servers (``tensorboard``, ``optuna-dashboard``) are
  checked for their program and the folder or database they read, not started.
- Placeholders (:data:`PLACEHOLDERS`) stand for what the reader supplies: ``<study>`` is the default
  study's folder, ``mypkg.policies:MyPolicy`` a small policy module this test writes.
- A duplicate of an earlier command runs once: the same words once the budget options (capped anyway) and
  ``FV_SB3_TINY=1`` are left out (``--jobs 2``, ``--trials 30`` / ``50``, ``--env-steps 50000``, ...).
"""

from __future__ import annotations

import os
import queue
import re
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

import preloaded
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PROGRAMS = ("python", "make", "pip", "tensorboard", "optuna-dashboard", "ray", "kubectl", "docker")
SERVERS = ("tensorboard", "optuna-dashboard")
SKIP_MARK = re.compile(r"<!--\s*docs-test:\s*skip\s+(.+?)\s*-->")
SKIP = {
    "make test": "the test suite itself",
}
"""Documented commands not run, with the reason (an exact command, comments and spacing aside)."""
EXPECTED_TO_FAIL: dict[str, str] = {}
"""Documented commands known to fail, with the reason: run and reported, not a failure of this test."""
PLACEHOLDERS = {
    "<study>": "mappo_network_aware_reward_v3",  # hpo/tune_reward.py's default study, runs/hpo/<study>/
    "SWITCH": "allocator",  # one of benchmarks/train_ab.py's switches
}
USER_POLICY = '''"""A policy of the reader's own (the docs' mypkg.policies:MyPolicy)."""

from fv_sb3.env.layout import EDGE, LOCAL


class MyPolicy:
    obs_layout = "local"
    name = "my_policy"

    def reset(self, env, seed=None):
        pass

    def act(self, observations):
        return {a: EDGE if i % 2 else LOCAL for i, a in enumerate(observations)}
'''
TIMEOUT_S = 600
_IGNORED = shutil.ignore_patterns(".git", ".venv", "__pycache__", ".mypy_cache", ".ruff_cache", ".pytest_cache", "*.egg-info")


def _ignored(folder: str, names: list[str]) -> set[str]:
    """What the working copy leaves out: version control, caches, and the top-level runs/ (a reader starts without it)."""
    return set(_IGNORED(folder, names)) | ({"runs"} if Path(folder) == ROOT else set())


@dataclass
class Command:
    """One documented command: where it is, its words, and what keeps it from running (if anything)."""

    doc: str
    line: int
    text: str
    skip: str | None = None
    words: list[str] = field(default_factory=list)

    @property
    def where(self) -> str:
        return f"{self.doc}:{self.line}"


def _program(words: list[str]) -> tuple[dict[str, str], list[str]]:
    env = {}
    while words and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", words[0]):
        k, v = words.pop(0).split("=", 1)
        env[k] = v
    return env, words


def extract(path: Path) -> list[Command]:
    """The commands of one Markdown file's shell blocks, in order."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[Command] = []
    i, mark = 0, None
    while i < len(lines):
        line = lines[i]
        if m := SKIP_MARK.search(line):
            mark = m.group(1)
        fence = re.match(r"^```(\w*)\s*$", line)
        if not fence:
            if line.strip() and not SKIP_MARK.search(line):
                mark = None
            i += 1
            continue
        lang, i = fence.group(1), i + 1
        start = i
        body: list[str] = []
        while i < len(lines) and not lines[i].startswith("```"):
            body.append(lines[i])
            i += 1
        i += 1
        if lang in ("bash", "sh", "shell"):
            out += _block_commands(path, start, body, mark)
        mark = None
    return out


def _block_commands(path: Path, start: int, body: list[str], mark: str | None) -> list[Command]:
    out = []
    j = 0
    while j < len(body):
        first, text = j, body[j]
        while text.rstrip().endswith("\\") and j + 1 < len(body):
            j += 1
            text = text.rstrip()[:-1] + " " + body[j].strip()
        j += 1
        try:
            words = shlex.split(text, comments=True)
        except ValueError:
            continue
        _, prog = _program(list(words))
        if not prog or not (prog[0] in PROGRAMS or prog[0].startswith(".venv/bin/")):
            continue
        clean = shlex.join(words)
        skip = mark if mark is not None else SKIP.get(clean)
        out.append(Command(str(path.relative_to(ROOT)), start + first + 1, clean, skip, words))
    return out


def documented() -> list[Command]:
    return [c for doc in DOCS for c in extract(doc)]


# ---- running them ------------------------------------------------------------------------------


def _paths(cmd: Command, work: Path) -> set[Path]:
    """The paths a command names (arguments with a / or a file suffix) and the folders it writes by default."""
    env, words = _program([_substitute(w) for w in cmd.words])
    found: set[Path] = set()
    for w in words[1:]:
        for part in w.split("=", 1)[-1].split(","):
            part = part.removeprefix("sqlite:///")
            if "/" in part or re.search(r"\.(zip|onnx|json|ya?ml|gif|mp4|db|csv)$", part):
                found.add(Path(os.path.normpath(part)))
    script = words[1] if words[0] == "python" and len(words) > 1 else ""
    if script == "experiments/ablation.py":  # its --out (given or not) and the record it compares with
        from fv_sb3.commands.ablation import parse_args

        try:
            args = parse_args([_substitute(w) for w in words[2:]])
        except SystemExit:  # a bad option: the command fails on its own, wherever it runs
            return found | {Path("runs"), Path("reports")}
        found.add(Path(os.path.normpath(args.out)))
        if args.compare_to != "none":
            found |= {Path(args.compare_to) / sc for sc in args.scenario}
    elif script.startswith("hpo/"):
        found.add(Path("runs/hpo"))
    elif script == "experiments/render.py":
        found.add(Path("episode.gif"))
    found.discard(Path(script))
    return found


def _overlap(a: set[Path], b: set[Path]) -> bool:
    return any(x == y or x in y.parents or y in x.parents for x in a for y in b)


def _option(words: list[str], flag: str, default: str = "") -> str:
    """The value a command gives ``flag`` (the next word), or ``default``."""
    return words[words.index(flag) + 1] if flag in words else default


def _record_target(words: list[str]) -> list[Path]:
    """The folders and files of the committed record that a record-writing command (``--out reports...``) makes anew."""
    out = _option(words, "--out")
    if not out or _record_report(words):  # a report rebuilt from what is there
        return []
    if out != "reports" and not out.startswith("reports/"):
        return []
    if out == "reports" and words[1] != "experiments/ablation.py":  # a script adding to the studies (a front, a figure)
        return []
    if words[1] == "experiments/ablation.py":
        methods = set(_option(words, "--methods", "").split(",")) - {""}
        scenarios = _option(words, "--scenario", "network_aware").split()
        if methods and methods <= {"planner", "oracle", "planning"}:  # rows of their own beside the record's:
            planners = {"planner", "oracle"} if "planning" in methods else methods  # theirs, and the statistics
            return [Path(out) / s / f for s in scenarios for f in ("stats.csv", *(f"runs/{m}" for m in sorted(planners)))]
        return [Path(out) / s for s in scenarios]
    return [Path(out)]


def _record_report(words: list[str]) -> list[Path]:
    """The committed record's folders a ``--report-only --out reports`` command rebuilds its report from. Such a
    command trains nothing: it runs on the record as committed, at the record's settings (without the caps)."""
    if words[1:2] != ["experiments/ablation.py"] or "--report-only" not in words or _option(words, "--out") != "reports":
        return []
    return [Path("reports") / sc for sc in _option(words, "--scenario", "network_aware").split()]


def _pyproject_extras() -> dict[str, str]:
    """pyproject.toml's extras: name -> its line of requirements (read as text: Python 3.10 has no tomllib)."""
    text = (ROOT / "pyproject.toml").read_text()
    block = text.split("[project.optional-dependencies]", 1)[1].split("\n[", 1)[0]
    return dict(re.findall(r"^([\w-]+)\s*=\s*(\[.*\])", block, re.M))


def _check(cmd: Command, work: Path) -> str | None:
    """A command that is checked, not run (make, pip, servers): the problem, or None."""
    _, words = _program(list(cmd.words))
    prog = words[0]
    if prog == "make":
        p = subprocess.run(["make", "-n", *words[1:]], cwd=work, capture_output=True, text=True)
        return None if p.returncode == 0 else f"make -n: {p.stderr.strip()[-500:]}"
    if prog == "pip":
        extras = _pyproject_extras()
        for w in words:
            for name in re.findall(r"\[([^\]]+)\]", w):
                missing = [e for e in name.split(",") if e not in extras]
                if missing:
                    return f"extra(s) {missing} not in pyproject.toml's optional-dependencies {sorted(extras)}"
        if "-c" in words and not (work / words[words.index("-c") + 1]).is_file():
            return f"constraints file {words[words.index('-c') + 1]} does not exist"
        return None
    if prog in SERVERS:
        offered = prog == "tensorboard" or any(f'"{prog}' in deps for deps in _pyproject_extras().values())
        if not offered:
            return f"{prog} is in no extra of pyproject.toml"
        if prog == "tensorboard" and shutil.which("tensorboard", path=str(Path(sys.executable).parent)) is None:
            return "tensorboard is not installed beside this Python"
        for path in _paths(cmd, work):
            if not (work / path).exists():
                return f"{path} does not exist: no earlier documented command makes it"
        return None
    return f"no rule for the program {prog!r}: mark its block <!-- docs-test: skip REASON --> or add it to SKIP"


def _command_env(env_vars: dict[str, str], work: Path) -> dict[str, str]:
    return {**os.environ, **env_vars, "FV_SB3_TINY": "1", "PYTHONPATH": str(work), "MPLBACKEND": "Agg",
            "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


def _preloadable(env_vars: dict[str, str], words: list[str]) -> bool:
    """Whether a command runs in a child of a :class:`preloaded.Server` as in a fresh interpreter: a ``python SCRIPT``
    whose environment asks nothing of the libraries' loading (:func:`preloaded.preloadable`)."""
    return (words[0] == "python" and preloaded.preloadable(words[1:], env_vars)
            and set(env_vars) <= {"FV_SB3_TINY", "PYTHONPATH"} and env_vars.get("PYTHONPATH", ".") == ".")


def _run(cmd: Command, work: Path, server: preloaded.Server | None = None) -> tuple[int, str, float]:
    """Run ``cmd`` in ``work``: in a child of ``server`` when it can (:func:`_preloadable`), else as a subprocess."""
    env_vars, words = _program(list(cmd.words))
    words = [_substitute(w) for w in words]
    for target in map(work.joinpath, _record_target(words)):
        shutil.rmtree(target) if target.is_dir() else target.unlink(missing_ok=True)
    env = _command_env(env_vars, work)
    for folder in _record_report(words):
        shutil.rmtree(work / folder, ignore_errors=True)
        shutil.copytree(ROOT / folder, work / folder)
        env.pop("FV_SB3_TINY")
    t0 = time.perf_counter()
    if server is not None and _preloadable(env_vars, words):
        with tempfile.NamedTemporaryFile("r", suffix=".out", dir=work.parent, errors="replace") as out:
            status = server.run(words[1:], work, env, Path(out.name), timeout=TIMEOUT_S)
            text = out.read()
        if status is None:
            return -1, f"timed out after {TIMEOUT_S} s\n{text[-3000:]}", time.perf_counter() - t0
        return status, text[-4000:], time.perf_counter() - t0
    if words[0].startswith(".venv/bin/"):
        words[0] = str(Path(sys.executable).parent / words[0].removeprefix(".venv/bin/"))
    elif words[0] == "python":
        words[0] = sys.executable
    try:
        p = subprocess.run(words, cwd=work, env=env, capture_output=True, text=True, timeout=TIMEOUT_S,
                           stdin=subprocess.DEVNULL)
        rc, tail = p.returncode, (p.stdout[-1500:] + p.stderr[-2500:])
    except subprocess.TimeoutExpired:
        rc, tail = -1, f"timed out after {TIMEOUT_S} s"
    return rc, tail, time.perf_counter() - t0


def _substitute(word: str) -> str:
    for k, v in PLACEHOLDERS.items():
        word = word.replace(k, v)
    return word


def prepare(work: Path) -> None:
    """The repository's files in ``work`` (not .git, .venv or runs/), and the placeholders' files."""
    shutil.copytree(ROOT, work, ignore=_ignored, dirs_exist_ok=True)
    (work / "mypkg").mkdir(exist_ok=True)
    (work / "mypkg" / "__init__.py").write_text("")
    (work / "mypkg" / "policies.py").write_text(USER_POLICY)


def run_all(commands: list[Command], work: Path, workers: int = 2, fresh: bool = False) -> list[tuple[Command, int, str, float]]:
    """Run ``commands`` in order in ``work``; a command waits for every earlier one sharing a path with it.
    ``fresh``: each in its own interpreter (else in children of :class:`preloaded.Server` processes, one per worker).
    Returns (command, exit status, output tail, seconds) for each command run."""
    servers: queue.Queue[preloaded.Server | None] = queue.Queue()
    for _ in range(workers):
        servers.put(None if fresh else preloaded.Server(_command_env({}, work), cwd=work))
    try:
        return _run_all(commands, work, workers, servers)
    finally:
        while not servers.empty():
            server = servers.get()
            if server is not None:
                server.close()


def _run_all(commands: list[Command], work: Path, workers: int,
             servers: queue.Queue[preloaded.Server | None]) -> list[tuple[Command, int, str, float]]:
    todo = [c for c in commands if c.skip is None]
    paths = [_paths(c, work) for c in todo]
    deps = [{j for j in range(i) if _overlap(paths[i], paths[j])} for i in range(len(todo))]
    done: set[int] = set()
    results: dict[int, tuple[Command, int, str, float]] = {}
    lock = threading.Lock()

    def job(i: int) -> None:
        cmd = todo[i]
        prog = _program(list(cmd.words))[1][0]
        if prog in ("make", "pip", *SERVERS):
            problem = _check(cmd, work)
            res = (cmd, 0 if problem is None else 1, problem or "", 0.0)
        else:
            server = servers.get()
            try:
                res = (cmd, *_run(cmd, work, server))
            finally:
                servers.put(server)
        with lock:
            results[i] = res
            print(f"[{len(results)}/{len(todo)}] exit {res[1]} in {res[3]:.1f} s: {cmd.where} {cmd.text}", flush=True)

    pending = list(range(len(todo)))
    running: dict[Future, int] = {}
    with ThreadPoolExecutor(workers) as pool:
        while pending or running:
            busy = set(running.values())
            for i in list(pending):
                if len(running) >= workers:
                    break
                if deps[i] <= done and not any(j in busy for j in deps[i]):
                    if any(j in pending for j in deps[i]):
                        continue
                    pending.remove(i)
                    running[pool.submit(job, i)] = i
                    busy.add(i)
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for f in finished:
                f.result()
                done.add(running.pop(f))
    return [results[i] for i in sorted(results)]


BUDGET_FLAGS = {"--" + name.replace("_", "-") for name in ("env_steps", "n_envs", "episodes", "eval_episodes", "trials",
                                                              "seeds", "seeds_per_trial", "eval_freq", "checkpoint_freq",
                                                              "jobs", "n_jobs", "n", "pairs", "warmup")}
"""Options whose values FV_SB3_TINY=1 caps: two commands differing only in them run the same."""


def _budget_free(words: list[str]) -> str:
    out, skip = [], False
    for w in words:
        if skip:
            skip = False
        elif w in BUDGET_FLAGS:
            skip = True
        elif w != "FV_SB3_TINY=1":
            out.append(w)
    return shlex.join(out)


def unique(commands: list[Command]) -> list[Command]:
    """The commands without those that would run as an earlier one does (:func:`_budget_free`)."""
    seen: set[str] = set()
    out = []
    for c in commands:
        key = _budget_free(c.words)
        if key not in seen:
            seen |= {key} if c.skip is None else set()  # a command not run never stands for one that is
            out.append(c)
    return out


# ---- the tests ---------------------------------------------------------------------------------


def test_the_docs_commands_are_found_and_every_skip_names_one():
    commands = documented()
    texts = {c.text for c in commands}
    assert len(commands) > 50
    assert {c.doc for c in commands} >= {"README.md", "docs/training.md", "docs/ablation.md", "docs/tuning.md", "docs/deploy.md"}
    for listed in (*SKIP, *EXPECTED_TO_FAIL):
        assert listed in texts, f"{listed!r} is listed in this test but documented nowhere: remove it"
    assert all(c.skip for c in commands if c.words[0] in ("ray", "kubectl", "docker"))


def test_a_vanished_flag_and_a_path_no_command_makes_fail(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("```bash\npython experiments/evaluate.py --policy mmde --no-such-flag\n"
                   "python experiments/evaluate.py --policy runs/nowhere/final_model.zip\n"
                   "tensorboard --logdir runs/nowhere\n```\n")
    work = tmp_path / "work"
    work.mkdir()
    for name in ("experiments", "fv_sb3"):
        (work / name).symlink_to(ROOT / name)
    commands = [Command("doc.md", c.line, c.text, c.skip, c.words) for c in _block_commands(ROOT / "README.md", 0,
                doc.read_text().splitlines()[1:-1], None)]
    results = run_all(commands, work)
    assert [rc for _, rc, _, _ in results] == [2, 2, 1]
    assert "--no-such-flag" in results[0][2] and "runs/nowhere" in results[1][2] and "no earlier" in results[2][2]


def _run_and_report(commands: list[Command], tmp_path: Path, fresh: bool = False) -> None:
    work = tmp_path / "repo"
    prepare(work)
    t0, cpu0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    results = run_all(commands, work, fresh=fresh)
    wall, cpu1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime
    failed = [(c, rc, tail) for c, rc, tail, _ in results if rc != 0 and c.text not in EXPECTED_TO_FAIL]
    slowest = sorted(results, key=lambda r: -r[3])[:5]
    print(f"{len(results)} commands run ({len(commands) - len(results)} skipped) in {wall:.0f} s, {cpu:.0f} CPU s; slowest: "
          + "; ".join(f"{c.text[:60]} {s:.1f} s" for c, _, _, s in slowest))
    assert not failed, "\n\n".join(f"{c.where}: {c.text}\nexit status {rc}\n{tail}" for c, rc, tail in failed)


def test_every_documented_command_runs(tmp_path):
    """All of them, in the docs' order, each in a child of a preloaded interpreter (``tests/preloaded.py``)."""
    _run_and_report(unique(documented()), tmp_path)


@pytest.mark.slow
def test_every_documented_command_runs_in_a_fresh_interpreter(tmp_path):
    """The same, each command its own ``python`` process as a reader runs it (``pytest -m slow``)."""
    _run_and_report(unique(documented()), tmp_path, fresh=True)


if __name__ == "__main__":  # python tests/test_docs_commands.py: list the commands and how each is treated
    for c in unique(documented()):
        print(f"{c.where:28} {'SKIP ' + c.skip if c.skip else ''} {c.text}")
    sys.exit(0)
