"""Does tuning beat the paper's defaults? Retrain a study's best.yaml at the full budget and compare.

    python hpo/compare_tuned.py --study-dir runs/hpo/mappo_network_aware_reward_v3 --seeds 5 --n-jobs 2
    python hpo/compare_tuned.py --study-dir reports/hpo/mappo_network_aware_reward_v2 \\
        --out reports/hpo/mappo_network_aware_reward_v2 --seeds 5 --n-jobs 2      # the study of record
    python hpo/compare_tuned.py --study-dir runs/hpo/mappo_network_aware_reward_v3 --launcher ray   # a Ray cluster

Trains the tuned settings (best.yaml: PPO hyperparameters and the tuned reward weights as training reward) and the defaults
(fv_sb3/marl/hyperparams/<method>.yml, Table II reward) for --seeds run seeds 0..S-1 at --env-steps, unless a run folder already holds
its final model (a rerun only evaluates), or --defaults-from names a folder with default runs to reuse (any */final_model.zip below it,
e.g. the ablation's MAPPO runs). --scenario takes a scenario file NAME.yml too and --env-config / --set change the env of every run
(docs/extend.md); a run folder trained with other env options is refused. Every final policy is evaluated under the DEFAULT reward (the
scenario's other options kept) with the learned rows' protocol (sampled actions; fv_sb3.evaluation.protocol). Per run the KPI means
are the unit; the comparison reports mean and IQM over runs with 95% percentile-bootstrap confidence intervals (10000 resamples), and
the tuned - default difference of means with its bootstrap CI. Results in --out (default runs/hpo/<study-dir name>/, the default folder
of that study): final/ (the runs), comparison.json, comparison.md, and the comparison section of --out's summary.md if it has one. With
--launcher ray each run is a Ray task of one CPU on the cluster at --ray-address (docs/cluster.md): the tuned YAML and a reused run's
folder travel with the task, and the run folders come back to --out.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fv_sb3.machine import apply_math_mode, mode_problem  # noqa: E402

apply_math_mode()  # --portable-math or FV_PORTABLE_MATH=1 takes effect before torch loads (fv_sb3.machine)

from fv_sb3.analysis import stats  # noqa: E402
from fv_sb3.cli import ShortUsageParser, apply_tiny, bad_option, module_installed  # noqa: E402
from fv_sb3.deploy.model_policy import policy_from_model  # noqa: E402
from fv_sb3.env.config import ConfigError, add_override_args  # noqa: E402
from fv_sb3.env.layout import EVAL_SEED_BASE, TUNING_SEED_BASE  # noqa: E402
from fv_sb3.env.scenario_file import resolve_scenario  # noqa: E402
from fv_sb3.evaluation.protocol import evaluate  # noqa: E402
from fv_sb3.io import atomic_write_json, atomic_write_text  # noqa: E402
from fv_sb3.launch.files import pack_folder  # noqa: E402
from fv_sb3.lifecycle import ignore_interrupts  # noqa: E402
from fv_sb3.marl.saved_models import METHODS, evaluation_overrides, load_model  # noqa: E402
from fv_sb3.scheduler import PoolExecutor, map_tasks  # noqa: E402
from fv_sb3.training.ownership import run_env_problem  # noqa: E402
from fv_sb3.training.run_folder import FINAL_MODEL  # noqa: E402
from fv_sb3.training.session import TrainConfig, train  # noqa: E402
from fv_sb3.tuning import setup_process  # noqa: E402

METRICS = ("episode_reward_mean", "completion_rate", "on_time_rate", "battery_usage", "mean_latency")
EPISODE_KEY = {"episode_reward_mean": "episode_reward"}
RESAMPLES = 10_000
"""Bootstrap resamples of the run-level intervals."""
STRATIFIED_RESAMPLES = 2_000
"""Bootstrap resamples of the episode-level statistics (as in the ablation)."""
SECTION = "## Tuned vs defaults at the full budget"
LAUNCHERS = ("local", "ray")


def _job(args: tuple) -> dict:
    variant, seed, run_dir, method, scenario, env_steps, hp_file, env_overrides, episodes, eval_dir = args
    path = Path(run_dir) / FINAL_MODEL
    wall = None
    if path.exists():
        model = load_model(path)
    else:
        cfg = TrainConfig(method=method, scenario=scenario, env_steps=env_steps, seed=seed, run_dir=run_dir,
                          hyperparams_file=hp_file, env_overrides=env_overrides, eval_freq=0, final_eval=False,
                          checkpoint_freq=0, progress_bar=False, torch_threads=1)
        res = train(cfg, command=["hpo/compare_tuned.py", variant, f"seed={seed}"])
        model, wall = res["model"], res["wall_s"]
    ev = evaluate(policy_from_model(model, deterministic=False), scenario=scenario, episodes=episodes,
                  seed=EVAL_SEED_BASE, env_overrides=evaluation_overrides(env_overrides))
    row = {"variant": variant, "seed": seed, "run_dir": run_dir, "wall_s": wall, **{m: float(ev[m]) for m in METRICS},
           "episodes": {m: [float(e[EPISODE_KEY.get(m, m)]) for e in ev["per_episode"]] for m in METRICS}}
    atomic_write_json(Path(eval_dir) / "default_reward_eval.json", row)  # ours, also for a reused run folder
    print(f"{variant} seed {seed}: reward {row['episode_reward_mean']:.1f}, completion {row['completion_rate']:.1f}%"
          + (f" ({wall:.0f} s)" if wall else " (reused)"), flush=True)
    return row


def compare(rows: Sequence[dict], seed: int = 0, stratified: bool = True) -> dict:
    """Per metric: mean and IQM over runs of each variant with bootstrap CIs, the tuned - default difference
    of means with its CI (one generator seeded ``seed``, drawn in that order), and, if ``stratified``, the
    ablation's episode-level statistics (:func:`fv_sb3.analysis.stats.compare`)."""
    rng = np.random.default_rng(seed)
    out: dict = {}
    for m in METRICS:
        d: dict = {}
        for variant in ("default", "tuned"):
            v = np.array([r[m] for r in rows if r["variant"] == variant])
            d[variant] = {"runs": v.tolist(), "mean": float(v.mean()),
                          "mean_ci": list(stats.bootstrap_ci(v, np.mean, reps=RESAMPLES, seed=rng)),
                          "iqm": float(stats.iqm_along(v)),
                          "iqm_ci": list(stats.bootstrap_ci(v, stats.iqm_along, reps=RESAMPLES, seed=rng))}
        a, b = np.array(d["tuned"]["runs"]), np.array(d["default"]["runs"])
        d["diff_mean"] = float(a.mean() - b.mean())
        d["diff_ci"] = list(stats.bootstrap_diff_ci(a, b, reps=RESAMPLES, seed=rng))
        if stratified:  # the ablation's statistics: stratified bootstrap over seeds then episodes, probability of improvement
            strata = {v: [np.array(r["episodes"][m]) for r in rows if r["variant"] == v] for v in ("tuned", "default")}
            d["stratified"] = stats.compare(strata, reference="tuned", reps=STRATIFIED_RESAMPLES, seed=seed)
        out[m] = d
    return out


def to_markdown(res: dict, info: dict) -> str:
    lines = [SECTION, "",
             f"{info['seeds']} training seeds (0..{info['seeds'] - 1}) x {info['env_steps']} env steps per variant; each "
             f"final policy evaluated under the **default** reward, {info['episodes']} episodes on env seeds "
             f"{EVAL_SEED_BASE}+i (sampled actions; the tuning used seeds {TUNING_SEED_BASE}+i, so these are unseen). "
             f"Unit: a run's mean over its episodes. Brackets: 95% percentile-bootstrap CIs over runs ({RESAMPLES} resamples).",
             f"Tuned: `{info['best']}` (trial {info.get('trial')}). Defaults: {info['defaults']}.", "",
             "| metric | default mean [CI] | tuned mean [CI] | default IQM [CI] | tuned IQM [CI] | tuned - default [CI] |",
             "|-|-|-|-|-|-|"]
    for m, d in res.items():
        f = lambda x: f"{x:.2f}"  # noqa: E731
        ci = lambda c: f"[{c[0]:.2f}, {c[1]:.2f}]"  # noqa: E731
        lines.append(f"| {m} | {f(d['default']['mean'])} {ci(d['default']['mean_ci'])} | {f(d['tuned']['mean'])} "
                     f"{ci(d['tuned']['mean_ci'])} | {f(d['default']['iqm'])} {ci(d['default']['iqm_ci'])} | "
                     f"{f(d['tuned']['iqm'])} {ci(d['tuned']['iqm_ci'])} | {d['diff_mean']:+.2f} {ci(d['diff_ci'])} |")
    if all("stratified" in d for d in res.values()):
        lines += ["", "Episode-level statistics as in the ablation (`fv_sb3.analysis.stats`: IQM over all episodes with the "
                  "two-stage stratified bootstrap, seeds then episodes; P(tuned > default) per episode pair):", "",
                  "| metric | default IQM [CI] | tuned IQM [CI] | P(tuned > default) [CI] |", "|-|-|-|-|"]
        for m, d in res.items():
            q, p = d["stratified"]["iqm"], d["stratified"]["poi"]["default"]
            lines.append(f"| {m} | {q['default']['iqm']:.2f} [{q['default']['low']:.2f}, {q['default']['high']:.2f}] | "
                         f"{q['tuned']['iqm']:.2f} [{q['tuned']['low']:.2f}, {q['tuned']['high']:.2f}] | "
                         f"{p['poi']:.2f} [{p['low']:.2f}, {p['high']:.2f}] |")
        lines.append("")
        lines.append("(For battery_usage and mean_latency lower is better, so P(tuned > default) < 0.5 favours tuning.)")
    r = res["episode_reward_mean"]
    lo, hi = r["diff_ci"]
    verdict = ("tuning **beats** the defaults on the default-reward objective (the difference's CI is above 0)" if lo > 0 else
               "tuning is **worse** than the defaults on the default-reward objective (the difference's CI is below 0)" if hi < 0 else
               "**no significant difference**: the CI of the difference contains 0, so this study does not show that "
               "tuning beats the defaults")
    lines += ["", f"Verdict (episode reward under the default reward): {verdict}.", ""]
    return "\n".join(lines)


def with_section(summary: str, md: str) -> str:
    """``summary`` with its comparison section replaced by ``md`` (it ends at the next ``## ``), or ``md`` appended."""
    if SECTION in summary:
        before, after = summary.split(SECTION, 1)
        rest = after.split("\n## ", 1)
        return before + md.strip() + "\n" + ("\n## " + rest[1] if len(rest) > 1 else "")
    return summary.rstrip() + "\n\n" + md


def build_parser() -> argparse.ArgumentParser:
    p = ShortUsageParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--study-dir", required=True, help="output folder of hpo/tune_reward.py (holds best.yaml)")
    p.add_argument("--best", default=None, help="tuned YAML (default: <study-dir>/best.yaml)")
    p.add_argument("--out", default=None,
                   help="output folder (default: runs/hpo/<study-dir name>/); give the study's own folder to add the "
                        "comparison to its summary.md")
    p.add_argument("--method", default="mappo", help="training method (default: mappo)")
    p.add_argument("--scenario", default="network_aware", help="env preset or scenario file NAME.yml (default: network_aware)")
    add_override_args(p)
    p.add_argument("--seeds", type=int, default=5, help="run seeds 0..S-1 per variant (default: 5)")
    p.add_argument("--env-steps", type=int, default=200_000, help="training budget per run (default: 200000)")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per run (default: 10)")
    p.add_argument("--n-jobs", type=int, default=1, help="worker processes with --launcher local (default: 1)")
    p.add_argument("--portable-math", action="store_true", help="the portable math mode: the same bytes on every x86-64 CPU with AVX2, "
                   "at a cost in speed (docs/results.md#reproducing-on-another-machine); FV_PORTABLE_MATH=1 does the same")
    p.add_argument("--launcher", default="local", help="where the runs train: local (--n-jobs processes of this machine) or ray "
                   "(one Ray task of one CPU per run on the cluster at --ray-address; pip install -e '.[ray]'; see docs/cluster.md)")
    p.add_argument("--ray-address", default="auto", help="the cluster of --launcher ray: auto (Ray's lookup: RAY_ADDRESS, a "
                   "cluster started on this machine with ray start, else a new one on this machine) or the head node's HOST:PORT")
    p.add_argument("--defaults-from", default=None,
                   help="folder with default runs to reuse, e.g. the ablation's reports/network_aware/runs")
    p.add_argument("--defaults-pattern", default="{method}_s{seed}/train",
                   help="run folder of seed S below --defaults-from (default: the ablation's {method}_s{seed}/train); "
                        "a seed without final_model.zip there is trained here")
    return p


def _label(job: tuple) -> str:
    return f"{job[0]} seed {job[1]}" if isinstance(job[0], str) else f"{job[0][0][0]} seed {job[0][0][1]}"


def _ray_call(job: tuple) -> tuple[tuple, dict[str, bytes | None], dict[str, bytes], list[str]]:
    """``job`` as :func:`fv_sb3.launch.ray_tasks.map_calls` takes it: the folders and files it needs, the ones it writes."""
    run_dir, hp_file, eval_dir = job[2], job[6], job[9]
    folders: dict[str, bytes | None] = {run_dir: pack_folder(run_dir) if (Path(run_dir) / FINAL_MODEL).is_file() else None}
    if eval_dir != run_dir:
        folders[eval_dir] = None  # a reused run folder stays as it is; the evaluation goes to eval_dir
    files = {hp_file: Path(hp_file).read_bytes()} if hp_file else {}
    return (job,), folders, files, [eval_dir]


def validate(a: argparse.Namespace, best: Path, out: Path) -> list[str]:
    """Every option checked before any work starts: the messages name the option, the value and what is allowed."""
    errors = []
    if not best.is_file():
        errors.append(f"--best {str(best)!r} does not exist; allowed: a tuned YAML such as <study-dir>/best.yaml "
                      "(run hpo/tune_reward.py first)")
    if a.method not in METHODS:
        errors.append(bad_option("method", a.method, ", ".join(METHODS)))
    try:
        resolve_scenario(a.scenario, a.env_config, a.set)
    except ConfigError as exc:
        errors.append(str(exc))
    for opt, val, low in (("seeds", a.seeds, 2), ("n-jobs", a.n_jobs, 1), ("env-steps", a.env_steps, 1),
                          ("episodes", a.episodes, 1)):
        if val < low:
            errors.append(bad_option(opt, val, f"an integer >= {low}"))
    if out.exists() and not out.is_dir():
        errors.append(f"--out {str(out)!r} is a regular file; allowed: a folder (created if missing)")
    try:
        a.defaults_pattern.format(method=a.method, seed=0)
    except (KeyError, IndexError, ValueError) as exc:
        errors.append(bad_option("defaults-pattern", a.defaults_pattern, f"a path with the fields {{method}} and {{seed}} ({exc})"))
    if a.launcher not in LAUNCHERS:
        errors.append(bad_option("launcher", a.launcher, ", ".join(LAUNCHERS)))
    elif a.launcher == "ray" and not module_installed("ray"):
        errors.append("--launcher 'ray' needs Ray, which is not installed here; allowed: local, or install it with "
                      "pip install -e '.[ray]'")
    if not a.ray_address.strip():
        errors.append(bad_option("ray-address", a.ray_address, "auto or the head node's HOST:PORT"))
    if a.defaults_from is not None and not Path(a.defaults_from).is_dir():
        errors.append(f"--defaults-from {a.defaults_from!r} is not a folder; allowed: a folder of default runs")
    return errors


def main(argv: Sequence[str] | None = None) -> int:
    p = build_parser()
    a = apply_tiny(p.parse_args(argv))
    study_dir = Path(a.study_dir)
    best = Path(a.best or study_dir / "best.yaml")
    out = Path(a.out) if a.out else ROOT / "runs" / "hpo" / study_dir.resolve().name
    errors = validate(a, best, out)
    if (problem := mode_problem(a.portable_math)) is not None:
        errors.append(problem)
    if errors:
        p.error("; ".join(errors))
    sc = resolve_scenario(a.scenario, a.env_config, a.set)  # checked by validate()
    tuned_env = {**((yaml.safe_load(best.read_text()) or {}).get("env_overrides") or {}), **sc.overrides}
    head = best.read_text().splitlines()[0]
    trial = head.split("trial ")[1].split(" ")[0] if "trial " in head else None
    jobs = []
    for s in range(a.seeds):
        tdir = str(out / "final" / "tuned" / f"seed_{s}")
        jobs.append(("tuned", s, tdir, a.method, sc.preset, a.env_steps, str(best), tuned_env, a.episodes, tdir))
    reused = []
    for s in range(a.seeds):
        run_dir = eval_dir = out / "final" / "default" / f"seed_{s}"
        if a.defaults_from:
            cand = Path(a.defaults_from) / a.defaults_pattern.format(method=a.method, seed=s)
            if (cand / FINAL_MODEL).exists():
                run_dir = cand
                reused.append(str(cand))
        jobs.append(("default", s, str(run_dir), a.method, sc.preset, a.env_steps, None, sc.overrides, a.episodes, str(eval_dir)))
    if problems := [pr for j in jobs if (pr := run_env_problem(j[2], j[4], j[7]))]:
        p.error(problems[0])
    setup_process()  # this process and its workers are the suite's
    defaults_desc = (f"fv_sb3/marl/hyperparams/{a.method}.yml and the Table II reward; "
                     + (f"{len(reused)} of {a.seeds} runs reused from {a.defaults_from} (`{a.defaults_pattern}`), "
                        f"the others trained here" if a.defaults_from else "trained here"))
    jobs.sort(key=lambda j: (j[1], j[0]))  # interleave variants
    if a.launcher == "ray":
        from fv_sb3.launch import ray_tasks  # Ray only with --launcher ray

        try:
            cluster = ray_tasks.connect(a.ray_address)
        except ray_tasks.RayUnavailable as exc:
            p.error(str(exc))
        print(f"{len(jobs)} runs as Ray tasks on {cluster['nodes']} node(s), {cluster['cpus']} CPUs", flush=True)
        rows = map_tasks(_job, [_ray_call(j) for j in jobs], ray_tasks.RayCalls(_job), label=_label)
        ray_tasks.shutdown()
        for r in rows:
            print(f"{r['variant']} seed {r['seed']}: reward {r['episode_reward_mean']:.1f}, completion "
                  f"{r['completion_rate']:.1f}%" + (f" ({r['wall_s']:.0f} s)" if r["wall_s"] else " (reused)"), flush=True)
    else:  # one fresh process per run, as each run starts from the same process state
        pool = PoolExecutor(_job, a.n_jobs, initializer=setup_process, max_tasks_per_child=1) if a.n_jobs > 1 else None
        rows = map_tasks(_job, jobs, pool, label=_label)
    res = compare(rows)
    info = {"seeds": a.seeds, "env_steps": a.env_steps, "episodes": a.episodes, "best": str(best), "trial": trial,
            "scenario": {"name": sc.name, "preset": sc.preset, "overrides": sc.overrides, "file": sc.file},
            "defaults": defaults_desc, "wall_s": {r["variant"] + f"_{r['seed']}": r["wall_s"] for r in rows}}
    atomic_write_json(out / "comparison.json", {"info": info, "runs": rows, "stats": res})
    md = to_markdown(res, info)
    atomic_write_text(out / "comparison.md", md)
    summary = out / "summary.md"
    if summary.exists():
        atomic_write_text(summary, with_section(summary.read_text(), md))
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored
