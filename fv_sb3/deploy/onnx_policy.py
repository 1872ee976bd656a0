"""An exported actor file (``.onnx``, :mod:`fv_sb3.deploy.onnx_export`) behind the evaluation protocol, run by ONNX Runtime.

:class:`OnnxPolicy` has the interface of :mod:`fv_sb3.evaluation.heuristics` (``obs_layout``, ``reset(env,
seed=None)``, ``act(observations)``), so :func:`fv_sb3.evaluation.protocol.evaluate` and
``experiments/evaluate.py --policy actor.onnx`` evaluate the file exactly as they evaluate a ``.zip``.
It reads the local layout (16 features per drone) and runs all drones of a step as one batch through
one single-threaded ``onnxruntime.InferenceSession``. The masked actor gets each drone's action mask
(the env's ``_masks()`` when it has one, else :func:`fv_sb3.deploy.model_policy.mask_from_local`, which a drone can
compute from its own features); the recurrent actor keeps each drone's LSTM state between steps and
flags the first step of an episode.

Actions are sampled as :class:`fv_sb3.deploy.model_policy.ModelPolicy` samples them: a numpy generator seeded by
``reset(env, seed)``, one uniform draw per drone against the cumulative probabilities
(``deterministic=True``: the most likely action).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fv_sb3.deploy.actor import sample_actions
from fv_sb3.deploy.model_policy import mask_from_local
from fv_sb3.deploy.onnx_export import INPUTS, decode_metadata
from fv_sb3.env.layout import LOCAL_OBS_DIM

__all__ = ["OnnxPolicy", "check_actor_file", "make_session"]


def make_session(path: str | Path) -> Any:
    """An ONNX Runtime session on ``path`` on the CPU with one thread (``intra_op_num_threads`` and
    ``inter_op_num_threads`` = 1), as a drone's single core would run it.

    :raises ImportError: onnxruntime is not installed (``pip install 'fv_sb3[onnx]'``)
    """
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ImportError("running an .onnx actor needs onnxruntime: pip install 'fv_sb3[onnx]'") from exc
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.log_severity_level = 3  # errors only
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])


def check_actor_file(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """The session and the metadata of an actor file written by :func:`fv_sb3.deploy.onnx_export.export_actor`.

    :raises ValueError: no such file, not an ONNX file, or an ONNX file without the actor's inputs
        and metadata; the message names the file
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such actor file (write one with experiments/export.py)")
    try:
        session = make_session(path)
    except ImportError:
        raise
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own exception types
        raise ValueError(f"{path} is not a readable ONNX file: {exc}") from exc
    meta = decode_metadata(session.get_modelmeta().custom_metadata_map)
    kind = meta.get("actor_kind")
    names = tuple(i.name for i in session.get_inputs())
    if kind not in INPUTS or names != INPUTS[kind] or "method" not in meta:
        raise ValueError(
            f"{path} is an ONNX file but not a FieldVision actor (inputs {list(names)}, actor_kind {kind!r}); "
            "export one with experiments/export.py"
        )
    return session, meta


class OnnxPolicy:
    """An exported actor file as an evaluation-protocol policy (see the module docstring).

    :param path: an actor file written by :func:`fv_sb3.deploy.onnx_export.export_actor`
    :param deterministic: take the most likely action instead of sampling

    Attributes read from the file's metadata: ``method`` (also ``name``), ``scenario`` and
    ``env_overrides`` (what the actor was trained on), ``metadata`` (all of it).
    """

    obs_layout = "local"

    def __init__(self, path: str | Path, deterministic: bool = False) -> None:
        self.path = Path(path)
        self.session, self.metadata = check_actor_file(self.path)
        self.deterministic = deterministic
        self.method: str = self.metadata["method"]
        self.name = self.method
        self.kind: str = self.metadata["actor_kind"]
        self.scenario: str | None = None if self.metadata.get("scenario") in (None, "unknown") else self.metadata["scenario"]
        self.env_overrides: dict[str, Any] = dict(self.metadata.get("env_overrides") or {})
        self.rng = np.random.default_rng()
        # the features the actor reads: the 16 local ones, then the observation options' it was trained with
        self._n_obs = len(self.metadata.get("observation_features") or ()) or LOCAL_OBS_DIM
        self._env: Any = None
        self._row: dict[str, int] = {}
        empty = np.zeros(0, np.float32)  # the LSTM states and episode starts, set by reset()
        self._h: np.ndarray = empty
        self._c: np.ndarray = empty
        self._starts: np.ndarray = empty
        if self.kind == "recurrent":
            self._layers, self._hidden = (int(v) for v in self.metadata["lstm_state_shape"])

    def reset(self, env: Any, seed: int | None = None) -> None:
        """Start an episode of ``env``: reseed the sampler with the episode's seed, clear the LSTM states."""
        self._env = env
        self.rng = np.random.default_rng(seed)
        agents = list(env.possible_agents)
        self._row = {a: i for i, a in enumerate(agents)}
        if self.kind == "recurrent":
            self._h = np.zeros((self._layers, len(agents), self._hidden), np.float32)
            self._c = np.zeros_like(self._h)
            self._starts = np.ones(len(agents), np.float32)

    def _masks(self, obs: np.ndarray) -> np.ndarray:
        env_masks = getattr(self._env, "_masks", None)
        if callable(env_masks):
            return np.asarray(env_masks(), dtype=bool)
        return np.stack([mask_from_local(o) for o in obs])

    def logits(self, obs: np.ndarray, agents: list[str] | None = None) -> np.ndarray:
        """The actor's logits for the drones' local features ``obs [n, 16]`` (advancing the LSTM states
        of ``agents``, in the order of ``obs``, for the recurrent actor)."""
        obs = np.ascontiguousarray(obs[:, : self._n_obs], dtype=np.float32)
        feeds: dict[str, np.ndarray] = {"obs": obs}
        if self.kind == "masked":
            feeds["action_mask"] = self._masks(obs)
        elif self.kind == "recurrent":
            rows = [self._row[a] for a in agents] if agents is not None else list(range(len(obs)))
            feeds.update(h=self._h[:, rows], c=self._c[:, rows], episode_start=self._starts[rows])
            logits, h, c = self.session.run(None, feeds)
            self._h[:, rows], self._c[:, rows], self._starts[rows] = h, c, 0.0
            return logits
        return self.session.run(None, feeds)[0]

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, int]:
        """One action per drone of ``observations`` (0 local, 1 edge, 2 cloud)."""
        agents = list(observations)
        z = self.logits(np.stack([observations[a] for a in agents]), agents).astype(np.float64)
        p = np.exp(z - z.max(axis=-1, keepdims=True))
        acts = sample_actions(p / p.sum(axis=-1, keepdims=True), self.rng, self.deterministic)
        return {a: int(u) for a, u in zip(agents, acts, strict=False)}

    def __repr__(self) -> str:
        return f"OnnxPolicy({str(self.path)!r}, method={self.method!r}, deterministic={self.deterministic})"
