"""The ablation of Table III: every method over seeds, held-out evaluation, honest statistics, a check against the record.

The logic of ``experiments/ablation.py``: its options (:class:`Args`, one definition per option, derived
from :class:`fv_sb3.study.jobs.AblationSettings`), their checks before any work (:func:`validate`,
:class:`OptionError`), the studies and jobs they ask for (:func:`plan_studies`, :func:`select_jobs`,
:func:`check_record`), and running and reporting one study (:func:`run_study`). The script reads top
to bottom: arguments, checks and plans, the launcher, the studies.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import platform
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fv_sb3.analysis.record import compare_to_record
from fv_sb3.analysis.reports import build_reports, recorded_bootstrap_reps, table3, write_csv
from fv_sb3.cli import (
    ShortUsageParser,
    add_dataclass_args,
    apply_presets,
    apply_tiny,
    bad_option,
    dataclass_from_namespace,
    explicit_dests,
    field_docs,
    module_installed,
    output_dir_problem,
    settings_from,
)
from fv_sb3.env import ConfigError, list_presets, make_config, mixture_members
from fv_sb3.env.config import SERVER_SCALINGS
from fv_sb3.env.scenario_file import Scenario, is_scenario_file, resolve_scenario
from fv_sb3.evaluation.heuristics import HEURISTICS
from fv_sb3.evaluation.planner import PLANNERS
from fv_sb3.evaluation.policy_spec import PolicySpecError, load_policy_spec
from fv_sb3.inputs import allowed_words, is_allowed
from fv_sb3.io import atomic_write_text
from fv_sb3.marl.method_spec import (
    MethodSpecError,
    is_method_factory,
    is_method_spec,
    load_method_spec,
    registered_methods,
)
from fv_sb3.marl.saved_models import METHODS
from fv_sb3.study.grid import GridPlan, GridReport, mismatch_message, run_grid, training_settings
from fv_sb3.study.jobs import (
    LEARNED,
    VARIANTS,
    AblationSettings,
    Job,
    base_method,
    build_grid,
    config_row,
    study_dir,
)
from fv_sb3.study.results import load_results, recorded_configs, recorded_jobs, recorded_methods

DEFAULT_METHODS = "default"
LAUNCHERS = ("local", "ray")


@dataclass
class Args(AblationSettings):
    """The command line: :class:`fv_sb3.study.jobs.AblationSettings`'s options (defined there), then this script's own."""

    scenario: list[str] = field(default_factory=lambda: ["network_aware"])
    """training scenario(s), each its own study in <out>/<scenario>/ (fv_sb3.env.list_presets()); a scenario file NAME.yml (name:,
    preset: and env options, docs/extend.md) is a study of its own in <out>/<name>/<preset>/"""
    env_config: str | None = None
    """YAML file of env options applied to every scenario (flat or by section); its study goes to <out>/<preset>-<hash>/<preset>/"""
    set: list[str] = field(default_factory=list)
    """override one env option of every scenario, repeatable, e.g. --set edge_busy_prob=0.3 (recorded in every job's settings;
    the study goes to <out>/<preset>-<hash of the overrides>/<preset>/, or <out>/<name>-<hash>/ on a scenario file)"""
    methods: str = DEFAULT_METHODS
    """comma-separated methods and groups: mappo, ippo, cppo, mappo_masked, mappo_lstm, any heuristic, the groups learned
    (mappo,ippo,cppo), variants (mappo_masked,mappo_lstm), heuristics (all nine), default (learned + heuristics), all; the
    planning references planner, oracle (group planning; in no other group: docs/results.md#planning-references); a
    configuration file NAME.yml (a hyperparameter YAML with a top-level method: key), trained as its own row <method>+NAME;
    or package.module:Name of your own (docs/extend.md): a policy (called with no arguments) is a heuristic row, a factory
    (env, hyperparams, seed) -> SB3 algorithm a learned row"""
    policy: list[str] = field(default_factory=list)
    """a policy of your own, package.module:Name (a class or factory called with no arguments, with obs_layout, reset(env, seed=None)
    and act(observations) as in fv_sb3.evaluation.heuristics), evaluated as a heuristic row named by its name attribute; repeatable"""
    seeds: str = "0-4"
    """training seeds: a range 0-4 and/or a comma list 0,1,7"""
    jobs: int = min(2, os.cpu_count() or 1)
    """worker processes, one torch thread each (0: run every job in this process); --launcher ray: the cluster's CPUs decide instead"""
    quick: bool = False
    """smoke test: 2 seeds x 2048 env steps of mappo and ippo, 3 episodes, 3 heuristics on 5 episodes, one generalization preset, no
    record check (options given explicitly win)"""
    out: str = "runs/ablation"
    """output root: <out>/<scenario>/ gets the run folders, tables and figures (--out reports writes the committed record);
    not given: runs/ablation at the paper's budget and protocol, runs/ablation-quick with --quick, and a folder named by the
    settings for any other budget (e.g. runs/ablation-2048steps-3ep), so two budgets never share a folder"""
    compare_to: str = "reports"
    """record to compare each scenario's Table III with, cell by cell (<dir>/<scenario>/table3.csv and stats.csv); none: no comparison"""
    overwrite: bool = False
    """redo the jobs whose folders hold results of other settings, and rebuild statistics made with other bootstrap replications"""
    generalization: list[str] = field(default_factory=lambda: ["auto"])
    """presets the network_aware-trained models are also evaluated on: auto (every other preset of the paper's tables, for network_aware
    only), none, or names (any preset)"""
    bootstrap_reps: int = 2000
    """bootstrap replications of the confidence intervals"""
    report_only: bool = False
    """rebuild the reports from the saved results of the grid asked for (methods and seeds not given: every one recorded under --out);
    train and evaluate nothing"""
    no_fast: bool = False
    """train with SB3's own rollout and update loops instead of the fast ones (AblationSettings.fast = False), e.g. to try a new loss"""
    no_figures: bool = False
    """write the tables only, not fig3 / fig4"""
    no_progress: bool = False
    """hide the progress bar"""
    launcher: str = "local"
    """where the jobs run: local (this machine's worker processes, --jobs) or ray (one Ray task of one CPU per job on the cluster at
    --ray-address, no shared filesystem needed; pip install -e '.[ray]'; see docs/cluster.md)"""
    ray_address: str = "auto"
    """the cluster of --launcher ray: auto (Ray's lookup: RAY_ADDRESS, a cluster started on this machine with ray start, else a new one
    on this machine) or the head node's HOST:PORT"""
    fleet_sizes: str = ""
    """fleet-size study: comma-separated drone counts, e.g. 4,8,16,32; each N is its own study in <out>/n<N>/<scenario>/ trained and
    evaluated with n_drones=N (no generalization cells, no record check); empty: the scenario's own fleet"""
    server_scaling: str | None = None
    """edge and cloud capacity as the fleet grows (env option server_scaling): fixed (contention grows with N) or per_drone (capacity x
    N / 4); recorded in every job's settings (default: the preset's, fixed)"""


NOT_FLAGS = ("eval_seed_base", "heuristic_seed", "eval_episodes_during_training", "n_envs", "env_overrides", "configs",
             "custom_methods")
"""AblationSettings fields kept at the protocol's values on the command line."""
NEGATED = ("fast",)
"""AblationSettings switches on by default, given on the command line as --no-<name> (Args.no_<name>)."""
MAX_FLEET = 256
"""Largest ``--fleet-sizes`` entry (a sanity bound: the CTDE state has 17 N + 23 features)."""
QUICK = dict(methods="mappo,ippo,onboard,random,mmde", seeds="0,1", env_steps=2048, episodes=3, heuristic_episodes=5,
             generalization=["easy"], eval_freq=1024, checkpoint_freq=1024, bootstrap_reps=200, compare_to="none")
"""--quick's values, applied to every option the command line does not give."""
OUT_NAMES = {"env_steps": "{}steps", "episodes": "{}ep", "heuristic_episodes": "{}hep", "eval_freq": "eval{}",
             "bootstrap_reps": "{}reps", "no_fast": "sb3loops"}
"""The settings that name the default ``--out`` when they differ from the paper's protocol (or from ``--quick``'s);
a switch's part is its name alone (``--no-fast``: ``runs/ablation-sb3loops``)."""


def build_parser() -> argparse.ArgumentParser:
    """Argparse parser derived from :class:`Args` (one definition per option); errors print a short usage."""
    parser = ShortUsageParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_args(parser, Args, append=("set",), exclude=NOT_FLAGS + NEGATED + ("policy",),
                       rename={"hyperparams_file": "--hyperparams", "env_config": "--env-config"})
    parser.add_argument("--policy", dest="policy", action="append", default=[], metavar="MODULE:NAME",
                        help=field_docs(Args)["policy"])
    return parser


def parse_args(argv: list[str] | None = None) -> Args:
    """The parsed command line; with ``--quick``, its presets fill every option not given explicitly."""
    parser = build_parser()
    args = dataclass_from_namespace(Args, parser.parse_args(argv))
    if args.quick:
        apply_presets(args, parser, argv, QUICK)
    for name in NEGATED:
        setattr(args, name, not getattr(args, f"no_{name}"))
    if "out" not in explicit_dests(parser, argv):
        args.out = default_out(args)
    return apply_tiny(args)  # FV_SB3_TINY=1 shrinks the budgets, not the folder their command names


def default_out(args: Args) -> str:
    """The output root when ``--out`` is not given: ``runs/ablation`` at the paper's budget and protocol,
    ``runs/ablation-quick`` with ``--quick``, plus a part for each setting of :data:`OUT_NAMES` that differs
    (``runs/ablation-2048steps-3ep``): a grid of one budget never meets the folders of another."""
    reference = Args(**(QUICK if args.quick else {}))  # type: ignore[arg-type]
    parts = [name.format(getattr(args, k)) for k, name in OUT_NAMES.items() if getattr(args, k) != getattr(reference, k)]
    return "-".join([Args.out + ("-quick" if args.quick else ""), *parts])


# ---- validation: every option, before any work --------------------------------------------------


class OptionError(ValueError):
    """A bad command-line option; the message names the option, the value and what is allowed."""


def _bad(option: str, value: Any, allowed: str) -> OptionError:
    return OptionError(bad_option(option, value, allowed))


def parse_methods(spec: str) -> tuple[list[str], dict[str, str]]:
    """Row names from ``--methods`` (groups expanded, order kept, duplicates dropped), and each configuration
    file's row ``<method>+<stem>`` -> the file."""
    groups = {"learned": list(LEARNED), "variants": list(VARIANTS), "heuristics": list(HEURISTICS),
              "default": [*LEARNED, *HEURISTICS], "all": [*LEARNED, *VARIANTS, *HEURISTICS], "planning": list(PLANNERS)}
    out: list[str] = []
    configs: dict[str, str] = {}
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        if item in groups:
            out.extend(groups[item])
        elif item in METHODS or item in HEURISTICS or item in PLANNERS:
            out.append(item)
        elif item.endswith((".yml", ".yaml")):
            try:
                row = config_row(item)
            except (ValueError, FileNotFoundError) as exc:
                raise OptionError(f"--methods {item!r}: {exc}") from None
            if configs.get(row, item) != item:
                raise OptionError(f"--methods: {configs[row]!r} and {item!r} both make the row {row!r}; rename one file")
            configs[row] = item
            out.append(row)
        else:
            raise _bad("methods", item, ", ".join([*METHODS, *HEURISTICS, *PLANNERS, *groups])
                       + ", or a configuration file NAME.yml with a top-level method: (comma-separated)")
    if not out:
        raise _bad("methods", spec, "at least one method")
    return list(dict.fromkeys(out)), configs


def split_specs(spec: str) -> tuple[str, list[str]]:
    """``--methods`` without its ``package.module:Name`` entries and installed methods' names (comma-separated), and those
    entries (a name as its ``package.module:factory``)."""
    items = [s.strip() for s in spec.split(",") if s.strip()]
    installed = registered_methods()  # entry points fv_sb3.methods: name -> package.module:factory
    own = [s for s in items if is_method_spec(s) or (s in installed and s not in (*METHODS, *HEURISTICS, *PLANNERS))]
    return ",".join(s for s in items if s not in own), [installed.get(s, s) if not is_method_spec(s) else s for s in own]


def load_own_methods(specs: list[str], taken: set[str]) -> tuple[dict[str, str], dict[str, str]]:
    """The ``package.module:Name`` entries of ``--methods``: (learned rows: name -> factory spec, policies: name ->
    spec), each imported and checked; ``taken``: the row names already used. Raises :class:`OptionError`."""
    learned: dict[str, str] = {}
    policies: dict[str, str] = {}
    for spec in dict.fromkeys(specs):
        try:
            obj = load_method_spec(spec, "--methods") if is_method_factory(_target(spec)) else None
            name = obj.name if obj is not None else load_policy_spec(spec, "--methods").name
        except (MethodSpecError, PolicySpecError) as exc:
            raise OptionError(str(exc)) from None
        if name in taken or name in HEURISTICS or name in METHODS or name in PLANNERS or name in learned or name in policies:
            raise OptionError(f"--methods {spec!r}: its name {name!r} is already a row of the table; give it another "
                              "name attribute (or another function name)")
        (learned if obj is not None else policies)[name] = spec
    return learned, policies


def _target(spec: str) -> Any:
    """The object ``package.module:Name`` names, or None when it cannot be imported (the loaders say why)."""
    module, _, attr = spec.partition(":")
    try:
        obj: Any = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except Exception:  # noqa: BLE001 - the loaders report the error in one line
        return None
    return obj


def parse_seeds(spec: str) -> list[int]:
    """Seeds from ``--seeds``: ``0-4``, ``0,1,7`` or a mix ``0-2,9``."""
    seeds: list[int] = []
    for part in (p.strip() for p in str(spec).split(",") if p.strip()):
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise _bad("seeds", spec, "integers >= 0 as a range A-B (A <= B) and/or a comma list, e.g. 0-4 or 0,1,7") from None
    if not seeds or any(s < 0 for s in seeds):
        raise _bad("seeds", spec, "integers >= 0 as a range A-B and/or a comma list, e.g. 0-4 or 0,1,7")
    return list(dict.fromkeys(seeds))


def parse_fleet_sizes(spec: str) -> list[int]:
    """Drone counts from ``--fleet-sizes``: a comma list ``4,8,16,32`` (order kept, duplicates dropped); ``""``: none."""
    allowed = f"comma-separated drone counts, integers 1..{MAX_FLEET}, e.g. 4,8,16,32"
    parts = [p.strip() for p in str(spec).split(",")]
    if parts == [""]:
        return []
    try:
        sizes = [int(p) for p in parts]
    except ValueError:
        raise _bad("fleet_sizes", spec, allowed) from None
    if any(not 1 <= n <= MAX_FLEET for n in sizes):
        raise _bad("fleet_sizes", spec, allowed)
    return list(dict.fromkeys(sizes))


def load_policies(specs: list[str], option: str = "--policy") -> dict[str, str]:
    """``--policy`` specs, each imported and checked: table name -> spec."""
    out: dict[str, str] = {}
    for spec in specs:
        try:
            name = load_policy_spec(spec, option).name
        except PolicySpecError as exc:
            raise OptionError(str(exc)) from None
        if name in HEURISTICS or name in METHODS or name in PLANNERS or name in out:
            raise OptionError(f"--policy {spec!r}: its name {name!r} is already a row of the table "
                              f"({'--policy ' + out[name] if name in out else 'a built-in method'}); give the class "
                              "another name attribute")
        out[name] = spec
    return out


def transfer_plan(args: Args, scenarios: list[str]) -> dict[str, list[str]]:
    """Training scenario -> presets its models are evaluated on (the generalization table)."""
    presets = list_presets()
    gen = list(args.generalization)
    if gen == ["none"]:
        return {}
    if gen == ["auto"]:
        table = list_presets(network_models=False)  # the paper's presets: the network-model presets are not in the grid
        plan = {"network_aware": [p for p in table if p != "network_aware"]} if "network_aware" in scenarios else {}
        for sc in scenarios:  # a mixture-trained model is evaluated on every member
            members = mixture_members(sc)
            if members is not None:
                plan[sc] = list(members)
        return plan
    for g in gen:
        if g not in presets:
            raise _bad("generalization", g, "auto, none, or preset names: " + ", ".join(presets))
    return {sc: [g for g in gen if g != sc] for sc in scenarios if sc == "network_aware" or len(scenarios) == 1}


@dataclass
class Study:
    """One study of the grid: its output root, its scenarios (presets) and the env options of every job (a scenario
    file's or ``--set``'s overrides, a fleet size's ``n_drones``)."""

    out: str
    env_overrides: dict[str, Any]
    label: str = ""
    """the fleet size of a fleet-size study (``N=8``)"""
    scenarios: list[str] = field(default_factory=list)
    """the presets trained, each its report folder <out>/<preset>/"""
    scenario: Scenario | None = None
    """the scenario of your own (a file or overrides) this study runs, None for plain presets"""
    transfers: dict[str, list[str]] = field(default_factory=dict)
    """training scenario -> presets its models are also evaluated on"""


@dataclass
class Grid:
    """The grid the command line asks for."""

    methods: list[str]
    seeds: list[int]
    transfers: dict[str, list[str]]
    policies: dict[str, str]
    settings: AblationSettings
    studies: list[Study] = field(default_factory=list)


def resolve_scenarios(args: Args) -> list[Scenario]:
    """``--scenario`` entries with ``--env-config`` and ``--set`` applied (:func:`fv_sb3.env.scenario_file.resolve_scenario`).
    Raises :class:`OptionError`."""
    presets = list_presets()
    out: list[Scenario] = []
    for sc in args.scenario:
        if not is_scenario_file(sc):
            try:
                mixture = mixture_members(sc)
            except ConfigError as exc:
                raise OptionError(f"--scenario: {exc}") from None
            if mixture is None and sc not in presets:
                raise _bad("scenario", sc, ", ".join(presets) + ", a mixture mix:NAME,NAME,... / mix:reference, "
                           "or a scenario file NAME.yml (docs/extend.md)")
        try:
            out.append(resolve_scenario(sc, args.env_config, args.set))
        except ConfigError as exc:
            raise OptionError(str(exc)) from None
    names: dict[str, Scenario] = {}
    for r in out:
        if r.custom and names.setdefault(r.name, r) != r:
            raise OptionError(f"--scenario: {names[r.name].file or names[r.name].preset!r} and {r.file or r.preset!r} are "
                              f"both named {r.name!r} with other options; give one file another name:")
    return out


def plan_studies(args: Args, given: set[str] | frozenset[str] = frozenset(),
                 scenarios: list[Scenario] | None = None) -> list[Study]:
    """The studies asked for: one per scenario of your own (``<out>/<name>``) and one for the plain presets
    (``--out`` itself), each split by ``--fleet-sizes`` (``.../n<N>``). Each study's env options are checked
    against its presets. Raises :class:`OptionError`."""
    sizes = parse_fleet_sizes(args.fleet_sizes)
    base: dict[str, Any] = {}
    if args.server_scaling is not None:
        if args.server_scaling not in SERVER_SCALINGS:
            raise _bad("server_scaling", args.server_scaling, ", ".join(SERVER_SCALINGS))
        base["server_scaling"] = args.server_scaling
    if sizes and "generalization" in given and list(args.generalization) != ["none"]:
        raise _bad("generalization", " ".join(args.generalization), "none with --fleet-sizes (fleet studies have no generalization cells)")
    groups: dict[str, tuple[Scenario | None, list[str]]] = {}
    for r in scenarios if scenarios is not None else resolve_scenarios(args):
        entry = groups.setdefault(r.name if r.custom else "", (r if r.custom else None, []))
        entry[1].append(r.preset)
    studies = []
    for name, (own, presets) in groups.items():
        root = Path(args.out) / name if own is not None else Path(args.out)
        overrides = dict(own.overrides) if own is not None else {}
        if sizes and "n_drones" in overrides:
            raise OptionError(f"--fleet-sizes {args.fleet_sizes!r}: scenario {name!r} sets n_drones={overrides['n_drones']}; "
                              "allowed: one of the two (--fleet-sizes sets each study's n_drones)")
        for st in ([Study(str(root / f"n{n}"), {**overrides, "n_drones": n, **base}, f"N={n}") for n in sizes]
                   or [Study(str(root), {**overrides, **base})]):
            st.scenarios, st.scenario = list(dict.fromkeys(presets)), own
            studies.append(st)
    for st in studies:
        for sc in st.scenarios:
            try:
                make_config(sc, **st.env_overrides)
            except ConfigError as exc:
                opt = "--fleet-sizes" if st.label else "--server-scaling"
                raise OptionError(f"{opt}: scenario {sc} with {st.env_overrides}: {exc}") from None
        if not sizes and (st.scenario is None or list(args.generalization) != ["auto"]):
            st.transfers = transfer_plan(args, st.scenarios)  # a scenario of your own: cells only where named
    return studies


def validate(args: Args, given: set[str] | frozenset[str] = frozenset()) -> Grid:
    """Check every option; return the grid asked for. Raises :class:`OptionError`.

    :param given: the options the command line gave explicitly (a missing --compare-to folder is an error then)
    """
    scenarios = resolve_scenarios(args)
    if args.launcher not in LAUNCHERS:
        raise _bad("launcher", args.launcher, ", ".join(LAUNCHERS))
    if args.launcher == "ray" and not module_installed("ray"):
        raise OptionError("--launcher 'ray' needs Ray, which is not installed here; allowed: local, or install it "
                          "with pip install -e '.[ray]'")
    if not args.ray_address.strip():
        raise _bad("ray_address", args.ray_address, "auto or the head node's HOST:PORT, e.g. 10.0.0.1:6379")
    studies = plan_studies(args, given, scenarios)
    rest, own = split_specs(args.methods)
    methods, configs = parse_methods(rest) if rest or not own else ([], {})
    custom, own_policies = load_own_methods(own, set(methods))
    methods += list(custom)
    if args.report_only and "methods" not in given:  # the configuration rows of the record, with their files
        for study in studies:
            for sc in study.scenarios:
                configs = {**recorded_configs(study.out, sc), **configs}
                custom = {**recorded_methods(study.out, sc), **custom}
    _check_numbers(args)
    problem = output_dir_problem(args.out)
    if problem:
        raise OptionError(f"--out {args.out!r} {problem}; allowed: a folder this user can write in (it is created)")
    if args.compare_to != "none" and (Path(args.compare_to).exists() or "compare_to" in given) \
            and not Path(args.compare_to).is_dir():
        raise _bad("compare_to", args.compare_to, "a folder holding <scenario>/table3.csv (e.g. reports), or none")
    if args.hyperparams_file is not None and not Path(args.hyperparams_file).is_file():
        raise _bad("hyperparams", args.hyperparams_file, "an existing YAML file (a default: block, optional per-scenario blocks)")
    resolved = str(Path(args.hyperparams_file).resolve()) if args.hyperparams_file else None
    settings = settings_from(AblationSettings, args, hyperparams_file=resolved, configs=configs, custom_methods=custom)
    presets = list(dict.fromkeys(sc for st in studies for sc in st.scenarios))
    for m in methods:
        for sc in presets if base_method(m) in METHODS or m in custom else ():
            try:
                training_settings(m, sc, settings)
            except (ValueError, FileNotFoundError, yaml.YAMLError) as exc:
                what = (f"--methods {configs[m]!r}" if m in configs else f"--methods {custom[m]!r}" if m in custom
                        else f"--hyperparams {args.hyperparams_file!r}" if args.hyperparams_file else f"the {m} hyperparameters")
                raise OptionError(f"{what} for method {m} on {sc}: {' '.join(str(exc).split())}") from None
    for study in studies:  # where the tables and figures go, checked before any job runs
        for sc in study.scenarios:
            problem = output_dir_problem(study_dir(study.out, sc))
            if problem:
                raise OptionError(f"--out {args.out!r}: the report folder {study_dir(study.out, sc)} {problem}; "
                                  "allowed: a folder this user can write in (it is created)")
    policies = {**load_policies(args.policy), **own_policies}
    transfers = studies[0].transfers if len(studies) == 1 else {}
    return Grid(methods, parse_seeds(args.seeds), transfers, policies, settings, studies)


def _check_numbers(args: Args) -> None:
    """The numeric options' ranges. Raises :class:`OptionError`."""
    parse_seeds(args.seeds)
    cpus = os.cpu_count() or 1
    if not isinstance(args.jobs, int) or not 0 <= args.jobs <= max(cpus, 1) * 4:
        raise _bad("jobs", args.jobs, f"an integer 0..{max(cpus, 1) * 4} (this machine has {cpus} cores; 0 = in-process)")
    for f in dataclasses.fields(AblationSettings):  # as declared: type, range, choices
        if not is_allowed(getattr(args, f.name), f.metadata):
            raise _bad(f.name, getattr(args, f.name), allowed_words(f.metadata))
    if not is_allowed(args.bootstrap_reps, {"check": "int>=1"}):
        raise _bad("bootstrap_reps", args.bootstrap_reps, "an integer >= 1")


SCENARIO_RECORD = "scenario.yml"
"""The scenario of your own a study runs (name, preset, overrides, file), at the study folder's root."""


def write_scenario(study: Study) -> None:
    """Record the scenario of your own ``study`` runs in ``<study.out>/scenario.yml`` (its jobs' settings record
    its overrides too: a rerun with other overrides is refused)."""
    sc = study.scenario
    if sc is not None:
        record = {"name": sc.name, "preset": sc.preset, "overrides": dict(sc.overrides), "file": sc.file,
                  "env_overrides": dict(study.env_overrides)}
        Path(study.out).mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(study.out) / SCENARIO_RECORD, yaml.safe_dump(record, sort_keys=False))


def select_jobs(args: Args, grid: Grid, given: set[str], study: Study | None = None) -> list[Job]:
    """The jobs of the grid asked for (of ``study``: its generalization cells); with --report-only, methods and seeds
    not given are the recorded ones."""
    out = Path(args.out)
    methods, seeds, policies = grid.methods, grid.seeds, grid.policies
    if args.report_only:
        rec = [j for sc in args.scenario for j in recorded_jobs(out, sc)]
        if not rec:
            raise OptionError(f"--report-only: --out {args.out!r} holds no results of {', '.join(args.scenario)}; "
                              "run the grid first, or give the --out it was written to")
        if "methods" not in given:
            methods = list(dict.fromkeys(j["method"] for j in rec if not j.get("policy")))
            if "policy" not in given:
                policies = {j["method"]: j["policy"] for j in rec if j.get("policy")}
        if "seeds" not in given:
            seeds = sorted({int(j["seed"]) for j in rec if j.get("seed") is not None})
    transfers = study.transfers if study is not None else grid.transfers
    return build_grid(out, args.scenario, methods, seeds, transfers, policies, custom=list(grid.settings.custom_methods))


def check_record(args: Args, plan: GridPlan) -> None:
    """Refuse (before any work) a grid whose folders hold results of other settings, or statistics made with
    other bootstrap replications, unless --overwrite. Raises :class:`OptionError`."""
    refused = {k: d for k, d in plan.mismatched.items() if k not in plan.fresh}
    if refused:
        choices = ("give the settings they were made with, or another --out" if args.report_only
                   else "use another --out, or --overwrite to redo those jobs")
        raise OptionError(f"--out {args.out!r}: {mismatch_message(refused)}; {choices}")
    for sc in args.scenario:
        root = study_dir(args.out, sc)
        reps = recorded_bootstrap_reps(root)
        if (root / "stats.csv").is_file() and reps != args.bootstrap_reps and not args.overwrite:
            made = f"{reps} replications" if reps is not None else "an unstated number of replications"
            raise OptionError(f"--bootstrap-reps {args.bootstrap_reps}: {root / 'stats.csv'} was made with {made}; "
                              f"use --bootstrap-reps {reps or 'N'}, another --out, or --overwrite to rebuild it")



def run_study(args: Args, argv: list[str] | None, grid: Grid, settings: AblationSettings, jobs: list[Job],
              plan: GridPlan, launcher: Any = None, launcher_where: str = "") -> int:
    """Run (or, with --report-only, only report) one study's planned jobs into ``args.out``; the exit status.

    :param launcher: makes the Ray executor of the settings (``--launcher ray``, connected), None for the local
        process pool
    :param launcher_where: where the Ray launcher's jobs run, for the first line"""
    out = Path(args.out)
    report_settings = dataclasses.asdict(settings)
    verdicts: list[str | None] = []
    failed: list[Job] = []

    def report() -> None:
        for sc in args.scenario:
            written = build_reports(out, sc, report_settings, reps=args.bootstrap_reps, figures=not args.no_figures,
                                    jobs=jobs, failed=failed)
            if written:
                print(f"{sc}: wrote " + ", ".join(str(p) for p in written.values()))
        for sc in args.scenario:
            show_table3(study_dir(out, sc))
            if args.compare_to != "none":
                line, verdict = record_check(study_dir(out, sc), study_dir(args.compare_to, sc), _command(argv))
                print(line)
                verdicts.append(verdict)

    if args.report_only:
        if plan.other_code:
            print(f"report: {len(plan.other_code)} of {len(plan.skip)} jobs from another code version")
        report()
        return 1 if "NOT consistent" in verdicts else 0

    where = f"{args.jobs} worker(s)" if launcher is None else launcher_where
    print(f"ablation: {len(jobs)} jobs ({', '.join(grid.methods + list(grid.policies))}; seeds {grid.seeds}; "
          f"scenarios {args.scenario}) with {where} into {out}/", flush=True)
    for reason in plan.corrupt.values():
        print(f"warning: {reason}; the job is redone", file=sys.stderr)
    t0 = time.perf_counter()
    status, rep = 0, None
    executor = launcher(settings) if launcher is not None else None

    def on_result(j: Job) -> None:  # tables refresh as train jobs finish (cheap); statistics and figures at the end
        if j.kind == "train":
            _refresh_table(out, j.scenario, report_settings, jobs)

    try:
        rep = run_grid(jobs, settings, n_jobs=args.jobs, progress=not args.no_progress, plan=plan, executor=executor,
                       on_result=on_result)
    except KeyboardInterrupt:
        print("\ninterrupted: finished results are kept; running trainings saved checkpoints; "
              "rerun the same command to resume", file=sys.stderr)
        status = 130
    wall = time.perf_counter() - t0
    for sc in args.scenario:
        _log_run(study_dir(out, sc), argv, args, grid, len(jobs), rep, wall, status)
    if executor is not None:
        print("\n".join(executor.stats.lines()))
    if rep is not None:
        print(summary_line(rep, wall))
        for k, v in rep.failed.items():
            print(f"  failed: {k}: {v}", file=sys.stderr)
        failed.extend(j for j in jobs if j.key in rep.failed)  # their rows say FAILED
        if rep.failed:
            status = 1
    report()
    if status == 0 and "NOT consistent" in verdicts:
        status = 1
    return status


def summary_line(rep: GridReport, wall: float) -> str:
    """``grid: N ran, M skipped (finished before; K jobs from another code version), F failed, ...``."""
    other = f"; {rep.other_code} jobs from another code version" if rep.other_code else ""
    redone = f" ({len(rep.redone)} redone: corrupt or overwritten)" if rep.redone else ""
    return (f"grid: {len(rep.finished)} ran{redone}, {len(rep.skipped)} skipped (finished before{other}), "
            f"{len(rep.failed)} failed, wall-clock {wall:.0f} s")


def show_table3(root: Path) -> None:
    """Print the title and the table of ``root/table3.md``."""
    path = root / "table3.md"
    if not path.is_file():
        return
    lines = path.read_text().splitlines()
    print("\n".join([lines[0], *(ln for ln in lines if ln.startswith("|"))]))


RECORD_CHECK = "record_check.md"
"""The record check's detail, cell by cell, beside the run's tables."""


def record_check(run_root: Path, record_root: Path, command: str | None = None) -> tuple[str, str | None]:
    """Compare ``run_root``'s Table III with the record in ``record_root``: the one-line verdict, and the verdict
    itself (None when there is nothing to compare). The detail is written to ``run_root/record_check.md``."""
    if run_root.resolve() == record_root.resolve():
        return f"record check: {run_root} is the record itself; nothing to compare", None
    check = compare_to_record(run_root, record_root)
    if check is None:
        return f"record check: no record {record_root / 'table3.csv'} to compare with", None
    detail = run_root / RECORD_CHECK
    atomic_write_text(detail, check.markdown(command))
    return check.summary(detail), check.verdict


def _command(argv: list[str] | None) -> str:
    return shlex.join([Path(sys.executable).name, "experiments/ablation.py", *(sys.argv[1:] if argv is None else argv)])


def _refresh_table(out: Path, scenario: str, settings: dict[str, Any], jobs: list[Job]) -> None:
    md, rows = table3(load_results(out, scenario, jobs), scenario, settings)
    atomic_write_text(study_dir(out, scenario) / "table3.md", md)
    write_csv(study_dir(out, scenario) / "table3.csv", rows)


def _log_run(root: Path, argv: list[str] | None, args: Args, grid: Grid, n_jobs: int,
             rep: GridReport | None, wall: float, status: int) -> None:
    root.mkdir(parents=True, exist_ok=True)
    line = {
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "command": _command(argv),
        "args": dataclasses.asdict(args), "methods": grid.methods, "policies": grid.policies, "seeds": grid.seeds,
        "grid_jobs": n_jobs, "ran": len(rep.finished) if rep else None, "skipped": len(rep.skipped) if rep else None,
        "failed": len(rep.failed) if rep else None, "wall_clock_s": round(wall, 1), "exit_status": status,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
    }
    with (root / "ablation_log.jsonl").open("a") as f:
        f.write(json.dumps(line) + "\n")


