"""HParams summaries: the session of a training run, and the protos shared with the tuning board.

A training run is one HParams session in its own folder (the TensorBoard run of its scalars):

- at the start of a new run (not of a resumed session), :func:`start_run_session` writes the experiment
  (the hyperparameters and metrics the HParams table shows) and the session start with the run's
  method, scenario, seed, options, PPO hyperparameters (``hp.*``), the training reward's weights in
  effect (``reward.*``) and any other env override (``env.*``);
- when the run finishes, :func:`end_run_session` writes the final held-out KPIs as ``final_eval/*``
  scalars (TensorBoard only) and the session end (status success).

An interrupted run has no session end until a resumed session finishes it; a resumed session writes
no second start. Both summaries sit at steps a resumed session's ``purge_step`` never hides.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Iterable, Mapping
from typing import Any

from tensorboard.compat.proto.summary_pb2 import Summary, SummaryMetadata
from tensorboard.plugins.hparams import api_pb2, metadata, plugin_data_pb2

from fv_sb3.dashboards.layout import RUN_LAYOUT, tensorboard_writer
from fv_sb3.env import make_config

RUN_METRICS = ("completion_rate", "on_time_rate", "battery_usage", "episode_reward_mean", "mean_latency",
               "deadline_violation")
"""Held-out KPIs of a run's HParams metrics: ``final_eval/<kpi>`` (final model) and ``eval/<kpi>`` (last evaluation)."""

STATUS = {"success": api_pb2.STATUS_SUCCESS, "failure": api_pb2.STATUS_FAILURE, "running": api_pb2.STATUS_RUNNING,
          "unknown": api_pb2.STATUS_UNKNOWN}


def hparam_value(value: Any) -> bool | float | str:
    """A value as the HParams plugin takes it: bools and numbers as they are, anything else as text."""
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    if value is None:
        return "none"
    if isinstance(value, (list, tuple)):
        return "x".join(str(v) for v in value) if all(isinstance(v, int) for v in value) else str(list(value))
    return str(value)


def _dtype(value: bool | float | str) -> int:
    if isinstance(value, bool):
        return api_pb2.DATA_TYPE_BOOL
    if isinstance(value, float):
        return api_pb2.DATA_TYPE_FLOAT64
    return api_pb2.DATA_TYPE_STRING


def experiment_summary(hparams: Mapping[str, bool | float | str], metrics: Iterable[tuple[str, str]],
                       time_created: float) -> Summary:
    """The HParams experiment: the hyperparameters (typed by ``hparams``' values) and ``(tag, description)`` metrics."""
    infos = [api_pb2.HParamInfo(name=k, type=_dtype(v)) for k, v in hparams.items()]
    metric_infos = [api_pb2.MetricInfo(name=api_pb2.MetricName(tag=tag), display_name=tag, description=text)
                    for tag, text in metrics]
    experiment = api_pb2.Experiment(hparam_infos=infos, metric_infos=metric_infos, time_created_secs=time_created)
    return _summary(metadata.EXPERIMENT_TAG, plugin_data_pb2.HParamsPluginData(experiment=experiment))


def session_start_summary(hparams: Mapping[str, bool | float | str], start_time: float, group: str | None = None) -> Summary:
    """The session start of one run or trial (``group``: its session group name; default: a hash of ``hparams``,
    so that sessions with the same values form one group)."""
    values = {k: hparams[k] for k in sorted(hparams)}
    if group is None:
        group = hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()
    info = plugin_data_pb2.SessionStartInfo(group_name=group, start_time_secs=start_time)
    for k, v in values.items():
        if isinstance(v, bool):
            info.hparams[k].bool_value = v
        elif isinstance(v, float):
            info.hparams[k].number_value = v
        else:
            info.hparams[k].string_value = str(v)
    return _summary(metadata.SESSION_START_INFO_TAG, plugin_data_pb2.HParamsPluginData(session_start_info=info))


def session_end_summary(status: str, end_time: float) -> Summary:
    """The session end, ``status`` one of :data:`STATUS`."""
    info = plugin_data_pb2.SessionEndInfo(status=STATUS[status], end_time_secs=end_time)
    return _summary(metadata.SESSION_END_INFO_TAG, plugin_data_pb2.HParamsPluginData(session_end_info=info))


def _summary(tag: str, data: plugin_data_pb2.HParamsPluginData) -> Summary:
    """A summary of the HParams plugin, its content serialized deterministically (a map's order is otherwise the
    process's), so that the same session gives the same bytes."""
    data.version = metadata.PLUGIN_DATA_VERSION
    content = data.SerializeToString(deterministic=True)
    meta = SummaryMetadata(plugin_data=SummaryMetadata.PluginData(plugin_name=metadata.PLUGIN_NAME, content=content))
    summary = Summary()
    summary.value.add(tag=tag, metadata=meta, tensor=metadata.NULL_TENSOR)
    return summary


# ---- a training run ---------------------------------------------------------------------------------


def run_hparams(cfg: Any, hp: Any) -> dict[str, bool | float | str]:
    """The HParams of a run: its identity and options, ``hp.*``, ``reward.*`` (the training reward in effect), ``env.*``."""
    env_cfg = make_config(cfg.scenario, **dict(cfg.env_overrides))
    reward = {f.name: getattr(env_cfg, f.name) for f in dataclasses.fields(env_cfg) if f.metadata.get("section") == "reward"}
    out: dict[str, Any] = {
        "method": cfg.method, "scenario": cfg.scenario, "seed": cfg.seed, "reward_mode": cfg.reward_mode,
        "env_steps": cfg.env_steps, "n_envs": cfg.n_envs, "fast": cfg.fast, "hyperparams_file": cfg.hyperparams_file,
    }
    out.update({f"hp.{k}": v for k, v in dataclasses.asdict(hp).items() if k not in out})  # the run's own budget, copies, mode
    out.update({f"reward.{k}": v for k, v in reward.items()})
    out.update({f"env.{k}": v for k, v in sorted(cfg.env_overrides.items()) if k not in reward})
    return {k: hparam_value(v) for k, v in out.items()}


def run_metrics() -> list[tuple[str, str]]:
    """The metrics of a run's HParams table."""
    return ([(f"final_eval/{k}", f"{k} of the final model on the held-out episodes") for k in RUN_METRICS]
            + [(f"eval/{k}", f"{k} at the last held-out evaluation during training") for k in RUN_METRICS])


def start_run_session(writer: Any, cfg: Any, hp: Any) -> None:
    """Write the experiment and the session start of a new run to its ``SummaryWriter`` (step 0)."""
    now = time.time()
    hparams = run_hparams(cfg, hp)
    writer.file_writer.add_summary(experiment_summary(hparams, run_metrics(), now), 0, now)
    writer.file_writer.add_summary(session_start_summary(hparams, now), 0, now)
    writer.flush()


def end_run_session(writer: Any, final_eval: Mapping[str, Any] | None, env_steps: int) -> None:
    """Write the final held-out KPIs (``final_eval/*``) and the session end of a finished run at ``env_steps``."""
    now = time.time()
    for k in RUN_METRICS:
        if final_eval and isinstance(final_eval.get(k), (int, float)):
            writer.add_scalar(f"final_eval/{k}", float(final_eval[k]), env_steps, walltime=now)
    writer.file_writer.add_summary(session_end_summary("success", now), env_steps, now)
    writer.flush()


def log_run_start(model: Any, cfg: Any, hp: Any, hparams: bool = True) -> None:
    """At the start of a new run: the hyperparameters as a TensorBoard text table (CleanRL style), the
    Custom Scalars layout (:data:`fv_sb3.dashboards.RUN_LAYOUT`) and, with ``hparams``, the HParams
    experiment and session start (:func:`start_run_session`); nothing when the run writes no TensorBoard events."""
    writer = tensorboard_writer(model.logger)
    if writer is None:
        return
    rows = {**{f"train.{k}": v for k, v in dataclasses.asdict(cfg).items()}, **{f"hp.{k}": v for k, v in dataclasses.asdict(hp).items()}}
    table = "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in rows.items())
    writer.add_text("hyperparameters", table, 0)
    writer.add_custom_scalars(RUN_LAYOUT)
    if hparams:
        start_run_session(writer, cfg, hp)
    writer.flush()


__all__ = [
    "RUN_METRICS", "STATUS", "end_run_session", "experiment_summary", "hparam_value", "log_run_start", "run_hparams", "run_metrics",
    "session_end_summary", "session_start_summary", "start_run_session",
]
