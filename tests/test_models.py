"""Saved models: the module layout of the suite, loading and checking model files, the env settings a model carries."""

from __future__ import annotations

import ast
import io
import re
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fv_sb3"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """fv_sb3 module -> the fv_sb3 modules it imports anywhere in its file (functions included)."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # `from fv_sb3 import algorithms` imports the submodule; `from fv_sb3.x import f`, module x
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in files else node.module for a in node.names]
            graph[mod] |= {t for t in targets if t in files and t != mod}
    return graph


def test_model_loading_lives_in_one_module_that_train_and_deploy_share():
    graph = _import_graph()
    assert "fv_sb3.marl.saved_models" in graph["fv_sb3.training.session"]
    assert "fv_sb3.marl.saved_models" in graph["fv_sb3.deploy.model_policy"]
    assert "fv_sb3.training.session" not in graph["fv_sb3.deploy.model_policy"]
    import fv_sb3.deploy.model_policy
    import fv_sb3.marl.saved_models
    import fv_sb3.training.session

    assert fv_sb3.training.session.load_model is fv_sb3.marl.saved_models.load_model is fv_sb3.deploy.model_policy.load_model


# ---- model files ------------------------------------------------------------------------------------

def save_models(folder: Path) -> dict[str, Path]:
    """Untrained models saved as training saves them: method -> path (easy, 3 drones, 20-step episodes)."""
    from fv_sb3.marl.vec_env import make_vec_env
    from fv_sb3.training.model_builder import build_model
    from fv_sb3.training.session import TrainConfig, resolve

    paths = {}
    for method in ("mappo", "ippo", "cppo", "mappo_masked", "mappo_lstm"):
        cfg, hp = resolve(TrainConfig(method=method, scenario="easy", n_envs=1, run_dir=str(folder),
                                      env_overrides={"n_drones": 3, "max_steps": 20, "reward_offload": 2.0},
                                      hyperparams=dict(n_steps=8, batch_size=24, actor_net=[8], critic_net=[8],
                                                       lstm_hidden_size=4)))
        env = make_vec_env(cfg.scenario, n_envs=1, env_overrides=cfg.env_overrides)
        build_model(cfg, hp, env).save(folder / f"{method}.zip")
        env.close()
        paths[method] = folder / f"{method}.zip"
    return paths


@pytest.fixture(scope="module")
def saved_models(tmp_path_factory) -> dict[str, Path]:
    return save_models(tmp_path_factory.mktemp("models"))


def _not_sb3_zip() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("notes.txt", "not a model")
    return buf.getvalue()


BAD_FILES = {
    "empty": (lambda good: b"", "is empty (0 bytes)"),
    "truncated": (lambda good: good[: len(good) // 2], "is not a zip archive"),
    "not-a-zip": (lambda good: b"policy: mappo\n" * 20, "is not a zip archive"),
    "zip-not-sb3": (lambda good: _not_sb3_zip(), "is a zip but not a Stable-Baselines3 model (no 'data' or 'policy.pth' member)"),
}


@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_a_bad_model_file_is_named_with_what_is_wrong(tmp_path, saved_models, kind):
    from fv_sb3.marl.saved_models import ModelFileError, load_model

    make, why = BAD_FILES[kind]
    path = tmp_path / "model.zip"
    path.write_bytes(make(saved_models["mappo"].read_bytes()))
    with pytest.raises(ModelFileError, match=re.escape(f"model file {path} {why}")) as exc:
        load_model(path)
    assert isinstance(exc.value, ValueError)
    with pytest.raises(ModelFileError, match="does not exist"):
        load_model(tmp_path / "missing.zip")


@pytest.mark.parametrize("method,layout", [("mappo", "local"), ("ippo", "local"), ("cppo", "ctde"),
                                            ("mappo_masked", "ctde"), ("mappo_lstm", "ctde")])
def test_a_saved_model_carries_the_env_it_was_trained_on(saved_models, method, layout):
    from fv_sb3.marl.saved_models import load_model, model_env

    env = model_env(load_model(saved_models[method]))
    assert (env.method, env.scenario, env.n_drones, env.obs_layout) == (method, "easy", 3, layout)
    assert env.env_overrides == {"n_drones": 3, "max_steps": 20, "reward_offload": 2.0}
