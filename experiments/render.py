"""Write one episode of a policy as an animation: a GIF (Pillow) or an MP4 (imageio + imageio-ffmpeg).

    python experiments/render.py --policy mmde --scenario network_pathloss --seed 42 --out episode.gif
    python experiments/render.py --policy runs/mappo/final_model.zip --deterministic --out mappo.gif
    python experiments/render.py --policy actor.onnx --scenario network_markov --out actor.mp4 --fps 8
    python experiments/render.py --policy edge --set max_steps=20 --out short.gif

The policy is loaded as ``experiments/evaluate.py`` loads it (a heuristic name, a saved model
``PATH.zip`` or an exported actor ``PATH.onnx``) and plays one episode on env seed ``--seed``; each
step gives one frame, the env's ``render_mode="rgb_array"`` image of the state after that step (the
field, the drones on their survey paths, their links coloured by bandwidth, the queues:
docs/simulator.md#rendering). The file is written atomically when the episode ends. An MP4 (H.264,
yuv420p, readable by every player) needs the ``video`` extra: ``pip install -e ".[video]"``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fv_sb3.cli import ShortUsageParser, add_dataclass_args, dataclass_from_namespace, output_file_problem, tiny_env_options
from fv_sb3.env import list_presets, make_config, parallel_env
from fv_sb3.env.config import ConfigError, add_env_args, env_overrides_from_args
from fv_sb3.evaluation.protocol import _accepts_seed, run_episode
from fv_sb3.io import atomic_path, atomic_write_bytes
from fv_sb3.lifecycle import ignore_interrupts

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import load_models, load_policy, resolve_policies  # noqa: E402  (the evaluation CLI's policy loading)

PROG = "render.py"
FORMATS = (".gif", ".mp4")
MP4_PACKAGES = ("imageio", "imageio_ffmpeg")
"""Modules an MP4 needs (the ``video`` extra of pyproject.toml)."""


@dataclass
class Args:
    policy: str = "mmde"
    """a heuristic name, a saved model PATH.zip or an exported actor PATH.onnx (one policy)"""
    scenario: str = "network_aware"
    """env preset (fv_sb3.env.list_presets())"""
    seed: int = 42
    """env seed of the episode"""
    out: str = "episode.gif"
    """the animation to write: PATH.gif (Pillow) or PATH.mp4 (needs the video extra: imageio, imageio-ffmpeg)"""
    fps: float = 5.0
    """frames (env steps) per second of the animation"""
    deterministic: bool = False
    """saved models: act with the most likely action instead of sampling"""


def build_parser() -> argparse.ArgumentParser:
    """Argparse parser built from :class:`Args`, plus every env option (``--set KEY=VALUE``, ``--env.X``)."""
    parser = ShortUsageParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_args(parser, Args)
    add_env_args(parser)
    return parser


class _Recorder:
    """The env as :func:`fv_sb3.evaluation.protocol.run_episode` plays it, keeping the frame of every step."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.frames: list[np.ndarray] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, seed: int | None = None, options: dict | None = None) -> Any:
        self.frames = []
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: dict[str, Any]) -> Any:
        out = self.env.step(actions)
        self.frames.append(self.env.render())
        return out


def record_episode(policy: Any, scenario: str, seed: int, overrides: dict[str, Any]) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Play one episode of ``policy``; return its frames (one per step) and the episode's KPIs."""
    env = parallel_env(scenario, obs_layout=getattr(policy, "obs_layout", "local"), render_mode="rgb_array", **overrides)
    rec = _Recorder(env)
    try:
        kpis = run_episode(rec, policy, seed, pass_seed=_accepts_seed(policy))
    finally:
        env.close()
    return rec.frames, kpis


def write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """Frames as an animated GIF (looping), written atomically."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps),
                       loop=0, optimize=False, disposal=1)


def missing_mp4_packages() -> list[str]:
    """The packages of :data:`MP4_PACKAGES` that are not installed, by their pip names."""
    return [m.replace("_", "-") for m in MP4_PACKAGES if importlib.util.find_spec(m) is None]


def write_mp4(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """Frames as an H.264 MP4 (yuv420p) through imageio's ffmpeg plugin (imageio-ffmpeg's binary), written atomically."""
    import imageio.v3 as iio

    data = iio.imwrite("<bytes>", np.stack([np.ascontiguousarray(f) for f in frames]), extension=".mp4",
                       plugin="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1,
                       ffmpeg_log_level="error")
    atomic_write_bytes(path, data)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    args = dataclass_from_namespace(Args, ns)
    # ---- every input checked before any work starts ----
    presets = list_presets()
    if args.scenario not in presets:
        parser.error(f"--scenario {args.scenario!r} is not a known preset; allowed: {', '.join(presets)}")
    if args.seed < 0:
        parser.error(f"--seed {args.seed}: allowed an integer >= 0")
    if not args.fps > 0:
        parser.error(f"--fps {args.fps}: allowed a number of frames per second > 0")
    out = Path(args.out)
    if out.suffix.lower() not in FORMATS:
        parser.error(f"--out {args.out!r}: allowed a file name ending in .gif or .mp4")
    if out.is_dir():
        parser.error(f"--out {args.out!r} is a folder; give the animation file PATH.gif or PATH.mp4")
    problem = output_file_problem(out)
    if problem:  # checked now, not once the episode is played
        parser.error(f"--out {args.out!r} {problem}; allowed: a file path in a folder this user can write in")
    missing = missing_mp4_packages() if out.suffix.lower() == ".mp4" else []
    if missing:
        parser.error(f"--out {args.out!r}: writing MP4 needs the video extra ({', '.join(missing)} not installed): "
                     "pip install -e '.[video]' (or pip install imageio imageio-ffmpeg); or write a .gif")
    try:
        policies = resolve_policies(args.policy)
    except ValueError as exc:
        parser.error(str(exc))
    if len(policies) != 1:
        parser.error(f"--policy {args.policy!r}: give one policy, not {len(policies)}")
    try:
        overrides = tiny_env_options(env_overrides_from_args(ns))  # FV_SB3_TINY=1: a short episode
        make_config(args.scenario, **overrides)
        models, _ = load_models(policies, args)  # a bad model file is named in one line, as evaluate.py does
    except (ConfigError, ValueError) as exc:
        parser.error(str(exc))

    policy = load_policy(policies[0], args, models)
    frames, kpis = record_episode(policy, args.scenario, args.seed, overrides)
    try:
        (write_gif if out.suffix.lower() == ".gif" else write_mp4)(out, frames, args.fps)
    except OSError as exc:  # the folder changed while the episode played
        parser.error(f"--out {args.out!r} cannot be written ({exc.strerror or exc})")
    h, w = frames[0].shape[:2]
    print(f"wrote {out}: {len(frames)} frames of {w}x{h} at {args.fps:g} fps; {policies[0]} on {args.scenario}, "
          f"env seed {args.seed}: completion {kpis['completion_rate']:.1f}%, episode reward {kpis['episode_reward']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored
