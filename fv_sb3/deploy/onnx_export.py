"""The decentralized actor of a saved model as an ONNX file: what one drone runs onboard.

:func:`export_actor` writes the actor of a ``mappo``, ``ippo``, ``mappo_masked`` or ``mappo_lstm``
model (each reads only the drone's 16 local features) as an ONNX graph with a dynamic batch axis
(one row per drone); :func:`export_runs` exports every final model of an ablation folder. CPPO is
refused: its actor reads the global state (every drone's features), which one drone does not have.

The graph (see :data:`INPUTS` and :data:`OUTPUTS`):

- ``mappo`` / ``ippo``: input ``obs`` float32 ``[batch, 16]`` (:data:`~fv_sb3.env.layout.LOCAL_FEATURES`,
  in that order; ``[batch, 16 + K]`` with the observation options' K features after them, named in the
  metadata's ``observation_features``), output ``logits`` float32 ``[batch, 3]``, the raw action-head logits
  (:data:`~fv_sb3.env.layout.ACTIONS`, in that order);
- ``mappo_masked``: inputs ``obs`` and ``action_mask`` bool ``[batch, 3]`` (True: the action is
  allowed); output ``logits`` with the masked-out actions set to :data:`MASKED_LOGIT`, as sb3-contrib's
  ``MaskableCategorical`` masks them (their probability underflows to 0);
- ``mappo_lstm``: inputs ``obs``, ``h`` and ``c`` float32 ``[layers, batch, hidden]``, ``episode_start``
  float32 ``[batch]`` (1.0 on an episode's first step: the state is zeroed first, as sb3-contrib does);
  outputs ``logits``, ``h_out``, ``c_out``: one step of the actor's LSTM, then its MLP and action head.

The export slices nothing: the caller feeds the 16 local features. The file's ``metadata_props``
(:data:`METADATA_KEYS`) hold the method, the training scenario and env overrides, the feature and
action names, the suite's version and the training command (the run folder's ``command.txt``), so an
actor file says what it is without its run folder. :func:`read_metadata` reads them back.
"""

from __future__ import annotations

import copy
import importlib.metadata
import io
import json
import warnings
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch as th
from torch import nn

from fv_sb3.env.layout import ACTIONS, LOCAL_FEATURES, LOCAL_OBS_DIM
from fv_sb3.env.obs_options import extra_names
from fv_sb3.io import atomic_write_bytes
from fv_sb3.marl.policies import CTDEMaskablePolicy, CTDERecurrentPolicy, reads
from fv_sb3.marl.saved_models import load_model

__all__ = [
    "EXPORTABLE_METHODS",
    "INPUTS",
    "MASKED_LOGIT",
    "METADATA_KEYS",
    "OUTPUTS",
    "ExportError",
    "actor_kind",
    "actor_module",
    "decode_metadata",
    "export_actor",
    "export_bytes",
    "export_runs",
    "find_run_models",
    "observation_features",
    "read_metadata",
    "saved_method",
]

EXPORTABLE_METHODS = ("mappo", "ippo", "mappo_masked", "mappo_lstm")
"""Methods whose actor reads only the drone's local features."""
MASKED_LOGIT = -1e8
"""The logit of a masked-out action (sb3-contrib's ``MaskableCategorical`` value)."""
OPSET = 17
"""ONNX opset of the exported graphs (ONNX Runtime 1.14 and later run it)."""

INPUTS = {
    "feedforward": ("obs",),
    "masked": ("obs", "action_mask"),
    "recurrent": ("obs", "h", "c", "episode_start"),
}
"""Graph input names by actor kind (:func:`actor_kind`)."""
OUTPUTS = {
    "feedforward": ("logits",),
    "masked": ("logits",),
    "recurrent": ("logits", "h_out", "c_out"),
}
"""Graph output names by actor kind."""

METADATA_KEYS = (
    "method", "actor_kind", "scenario", "env_overrides", "observation_features", "actions", "actor_net",
    "lstm_state_shape", "fv_sb3_version", "training_command",
)
"""The ``metadata_props`` keys of an exported file (``lstm_state_shape`` for ``mappo_lstm`` only)."""
_JSON_KEYS = ("env_overrides", "observation_features", "actions", "actor_net", "lstm_state_shape")


class ExportError(ValueError):
    """A model that cannot be exported (a centralized actor, or not a saved model); the message says why."""


# ---- the actor as a torch module --------------------------------------------------------------------


def actor_kind(policy: Any) -> str:
    """``feedforward`` (mappo / ippo), ``masked`` or ``recurrent``: the graph an actor exports to.

    :raises ExportError: the actor reads more than the drone's local features (CPPO)
    """
    mode = getattr(policy, "ctde_mode", None)
    if mode is None:
        raise ExportError(f"{type(policy).__name__} is not a FieldVision CTDE policy (fv_sb3.marl.policies)")
    if reads(mode)["actor"] != ("local",):
        raise ExportError(
            f"a {mode} actor reads the global state (every drone's features), so it cannot run on one drone; "
            f"export one of {', '.join(EXPORTABLE_METHODS)}"
        )
    if isinstance(policy, CTDEMaskablePolicy):
        return "masked"
    if isinstance(policy, CTDERecurrentPolicy):
        return "recurrent"
    return "feedforward"


class _ActorHead(nn.Module):
    """The actor MLP and the action head: local features (or the LSTM's output) -> raw logits."""

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.net = nn.Sequential(*copy.deepcopy(list(policy.mlp_extractor.policy_net)),
                                 copy.deepcopy(policy.action_net))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.net(x)


class FeedForwardActor(nn.Module):
    """``obs [batch, 16] -> logits [batch, 3]`` (mappo, ippo)."""

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.head = _ActorHead(policy)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.head(obs)


class MaskedActor(FeedForwardActor):
    """``obs [batch, 16], action_mask [batch, 3] -> logits [batch, 3]``, masked-out logits set to
    :data:`MASKED_LOGIT` (mappo_masked)."""

    def forward(self, obs: th.Tensor, action_mask: th.Tensor) -> th.Tensor:  # type: ignore[override]
        logits = self.head(obs)
        return th.where(action_mask.bool(), logits, th.full_like(logits, MASKED_LOGIT))


class RecurrentActor(nn.Module):
    """One LSTM step of the actor: ``obs, h, c, episode_start -> logits, h_out, c_out`` (mappo_lstm).

    The state is multiplied by ``1 - episode_start`` before the step, as sb3-contrib's
    ``RecurrentActorCriticPolicy._process_sequence`` does for a sequence of one step.
    """

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.lstm = copy.deepcopy(policy.lstm_actor)
        self.head = _ActorHead(policy)

    def forward(self, obs: th.Tensor, h: th.Tensor, c: th.Tensor, episode_start: th.Tensor):
        keep = (1.0 - episode_start).view(1, -1, 1)
        out, (h_out, c_out) = self.lstm(obs.unsqueeze(0), (keep * h, keep * c))
        return self.head(out.squeeze(0)), h_out, c_out


def actor_module(model: Any) -> nn.Module:
    """The actor of ``model`` (or of its policy) as a torch module reading the 16 local features, in
    eval mode, on the CPU, detached from the policy (a copy of its layers)."""
    policy = getattr(model, "policy", model)
    kind = actor_kind(policy)
    actors: dict[str, type[nn.Module]] = {"feedforward": FeedForwardActor, "masked": MaskedActor, "recurrent": RecurrentActor}
    module = actors[kind](policy)
    return module.to("cpu").eval()


def _example_inputs(module: nn.Module, n_obs: int = LOCAL_OBS_DIM, batch: int = 2) -> tuple[th.Tensor, ...]:
    obs = th.zeros(batch, n_obs)
    if isinstance(module, MaskedActor):
        return obs, th.ones(batch, len(ACTIONS), dtype=th.bool)
    if isinstance(module, RecurrentActor):
        state = th.zeros(module.lstm.num_layers, batch, module.lstm.hidden_size)
        return obs, state, state.clone(), th.ones(batch)
    return (obs,)


# ---- saved models -----------------------------------------------------------------------------------


def saved_method(path: str | Path) -> str:
    """The method recorded in a saved model (``.zip``) without loading it.

    :raises FileNotFoundError: no file at ``path``
    :raises ExportError: the file is not a model saved by :func:`fv_sb3.training.session.train`
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file (give RUN_DIR/final_model.zip)")
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as exc:
        raise ExportError(f"{path} is not a model saved by fv_sb3 training (a Stable-Baselines3 .zip): {exc}") from exc
    method = data.get("fv_method")
    if not isinstance(method, str):
        raise ExportError(f"{path} is a Stable-Baselines3 model without an fv_method: not trained by fv_sb3.training.session")
    return method


def _load(path: Path) -> Any:
    method = saved_method(path)
    if method not in EXPORTABLE_METHODS:
        raise ExportError(
            f"{path} is a {method} model: its actor reads the global state (every drone's features), so it "
            f"cannot run on one drone; export one of {', '.join(EXPORTABLE_METHODS)}"
        )
    try:
        return load_model(path)
    except Exception as exc:  # noqa: BLE001 - a corrupt archive fails in SB3 in many ways
        raise ExportError(f"{path} could not be loaded as an fv_sb3 model: {type(exc).__name__}: {exc}") from exc


def _training_command(model_path: Path | None) -> str:
    if model_path is None:
        return "unknown"
    command = model_path.parent / "command.txt"
    if not command.is_file():
        return "unknown"
    return command.read_text(encoding="utf-8", errors="replace").strip() or "unknown"


def _version() -> str:
    try:
        return importlib.metadata.version("fv_sb3")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def observation_features(model: Any) -> list[str]:
    """The names of the features the actor of ``model`` reads, in order: the 16 local features, then the observation
    options' features it was trained with (:mod:`fv_sb3.env.obs_options`)."""
    n_extra = getattr(getattr(model, "policy", model), "obs_extra", 0)
    extra = extra_names(dict(getattr(model, "fv_env_overrides", None) or {}))
    if len(extra) != n_extra:  # a bare policy (no env overrides): the option features by position
        extra = tuple(f"option_{i}" for i in range(n_extra))
    return [*LOCAL_FEATURES, *extra]


def _metadata(model: Any, kind: str, command: str) -> dict[str, str]:
    policy = getattr(model, "policy", model)
    method = getattr(model, "fv_method", None) or {"masked": "mappo_masked", "recurrent": "mappo_lstm"}.get(
        kind, policy.ctde_mode)
    props: dict[str, Any] = {
        "method": method,
        "actor_kind": kind,
        "scenario": getattr(model, "fv_scenario", None) or "unknown",
        "env_overrides": dict(getattr(model, "fv_env_overrides", None) or {}),
        "observation_features": observation_features(model),
        "actions": list(ACTIONS),
        "actor_net": list(policy.actor_net),
        "fv_sb3_version": _version(),
        "training_command": command,
    }
    if kind == "recurrent":
        props["lstm_state_shape"] = [policy.lstm_actor.num_layers, policy.lstm_actor.hidden_size]
    return {k: json.dumps(v, sort_keys=True, default=str) if k in _JSON_KEYS else str(v) for k, v in props.items()}


def decode_metadata(props: Mapping[str, str]) -> dict[str, Any]:
    """``metadata_props`` as written by :func:`export_actor`, with the JSON values decoded."""
    return {k: json.loads(v) if k in _JSON_KEYS else v for k, v in props.items()}


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata of an exported actor file (decoded, see :func:`decode_metadata`)."""
    import onnx

    proto = onnx.load(str(path), load_external_data=False)
    return decode_metadata({p.key: p.value for p in proto.metadata_props})


# ---- export -----------------------------------------------------------------------------------------


def export_bytes(model: Any, command: str = "unknown") -> bytes:
    """The ONNX file of ``model``'s actor (a loaded model or a CTDE policy), checked by ``onnx.checker``.

    :param command: the training command to record (``training_command``)
    """
    import onnx

    module = actor_module(model)
    kind = actor_kind(getattr(model, "policy", model))
    inputs, outputs = INPUTS[kind], OUTPUTS[kind]
    batch_axis = {"h": 1, "c": 1, "h_out": 1, "c_out": 1}
    dynamic_axes = {name: {batch_axis.get(name, 0): "batch"} for name in (*inputs, *outputs)}
    buf = io.BytesIO()
    with th.no_grad(), warnings.catch_warnings():
        # the LSTM's initial state is an input of the graph, which is what its batch-size warning asks for;
        # the tracer's notes on the LSTM's shape checks and the exporter's deprecation notes say nothing here
        warnings.filterwarnings("ignore", message="Exporting a model to ONNX with a batch_size other than 1")
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=th.jit.TracerWarning)
        example = _example_inputs(module, LOCAL_OBS_DIM + getattr(getattr(model, "policy", model), "obs_extra", 0))
        th.onnx.export(module, example, buf, input_names=list(inputs), output_names=list(outputs),
                       dynamic_axes=dynamic_axes, opset_version=OPSET, dynamo=False)
    proto = onnx.load_from_string(buf.getvalue())
    proto.doc_string = (f"FieldVision-SB3 {kind} actor of one drone: {', '.join(inputs)} -> {', '.join(outputs)} "
                        "(see metadata_props)")
    onnx.helper.set_model_props(proto, _metadata(model, kind, command))
    onnx.checker.check_model(proto, full_check=True)
    return proto.SerializeToString()


def export_actor(model: str | Path | Any, out: str | Path, command: str | None = None) -> Path:
    """Export the actor of ``model`` (a saved ``.zip`` path or a loaded model) to ``out``, atomically.

    :param command: the training command to record; default: the ``command.txt`` beside a model path
        (``unknown`` when absent or when ``model`` is not a path)
    :raises FileNotFoundError: no file at the model path
    :raises ExportError: a CPPO model, or a file that is not a model saved by fv_sb3 training
    :return: ``out``
    """
    model_path = Path(model) if isinstance(model, (str, Path)) else None
    if model_path is not None:
        model = _load(model_path)
    data = export_bytes(model, command if command is not None else _training_command(model_path))
    out = Path(out)
    atomic_write_bytes(out, data)
    return out


def find_run_models(runs: str | Path) -> dict[str, Path]:
    """The final models under ``runs`` (``**/train/final_model.zip``, the ablation's run folders
    ``<scenario>/runs/<method>_s<seed>/train/``), by the run name ``<method>_s<seed>``.

    :raises ExportError: two runs share a name (``runs`` holds several scenarios: give one of them)
    """
    found: dict[str, Path] = {}
    for path in sorted(Path(runs).glob("**/train/final_model.zip")):
        name = path.parent.parent.name
        if name in found:
            raise ExportError(
                f"--runs {runs}: two runs are named {name} ({found[name]} and {path}); give the folder of one "
                "scenario (e.g. reports/network_aware) so that each actor file name is unique"
            )
        found[name] = path
    return found


def export_runs(runs: str | Path, out_dir: str | Path, log: Callable[[str], None] = print) -> dict[str, Path]:
    """Export the actor of every final model under ``runs`` as ``out_dir/<method>_s<seed>.onnx``.

    CPPO runs are skipped with a note through ``log``. Each file is written atomically, so an
    interrupted export leaves whole files only; a rerun writes them all again.

    :return: ``{run name: written file}``
    """
    written: dict[str, Path] = {}
    for name, path in find_run_models(runs).items():
        method = saved_method(path)
        if method not in EXPORTABLE_METHODS:
            log(f"skipped {path}: a {method} actor reads the global state, so it cannot run on one drone")
            continue
        written[name] = export_actor(path, Path(out_dir) / f"{name}.onnx")
        log(f"wrote {written[name]} ({method})")
    return written
