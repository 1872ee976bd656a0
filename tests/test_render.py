"""Pictures of an episode (docs/simulator.md#rendering): the ansi and rgb_array frames, and experiments/render.py."""

from __future__ import annotations

import importlib.util
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import preloaded
import pytest
from PIL import Image

from fv_sb3.env import parallel_env
from fv_sb3.env.render import FRAME_SIZE_PX

ROOT = Path(__file__).resolve().parents[1]
W, H = FRAME_SIZE_PX


def play(env, steps: int, action: int = 1, seed: int = 0, render: bool = True):
    """Reset on ``seed`` and play ``steps`` steps of a constant action; return the frames and the observations."""
    obs, _ = env.reset(seed=seed)
    frames, seen = [env.render()] if render else [], [obs]
    for _ in range(steps):
        obs, *_ = env.step(dict.fromkeys(env.agents, action))
        seen.append(obs)
        if render:
            frames.append(env.render())
    return frames, seen


def test_render_modes_follow_pettingzoo():
    assert parallel_env().metadata["render_modes"] == ["ansi", "rgb_array"]
    assert parallel_env().render_mode is None and parallel_env().render() is None
    with pytest.raises(ValueError, match="render_mode='human'"):
        parallel_env(render_mode="human")


@pytest.mark.parametrize("scenario, n_drones", [("network_aware", 4), ("network_pathloss", 4), ("network_markov", 32),
                                                ("paper_network_aware", 8)])
def test_rgb_frame_is_an_image_that_changes_from_step_to_step(scenario, n_drones):
    env = parallel_env(scenario, render_mode="rgb_array", n_drones=n_drones)
    frames, _ = play(env, 3)
    for f in frames:
        assert isinstance(f, np.ndarray) and f.shape == (H, W, 3) and f.dtype == np.uint8
        assert f.std() > 10  # a picture, not a blank canvas
    assert all(not np.array_equal(a, b) for a, b in zip(frames, frames[1:]))
    again, _ = play(env, 3)
    assert all(np.array_equal(a, b) for a, b in zip(frames, again))  # same seed, same pictures


def test_drones_move_along_their_paths_in_the_picture():
    """Under pathloss the drones fly 10 m a step: frames 30 steps apart differ in the field panel."""
    env = parallel_env("network_pathloss", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(30):
        env.step(dict.fromkeys(env.agents, 0))
    field = (slice(60, 420), slice(40, 380))
    assert np.abs(first[field].astype(int) - env.render()[field].astype(int)).sum() > 1000


def test_ansi_frame_shows_every_drone_s_queue_battery_link_and_last_action():
    env = parallel_env("network_aware", n_drones=6, render_mode="ansi")
    env.reset(seed=0)
    first = env.render()
    assert first.startswith("t=0/300") and "last=-" in first
    env.step({a: k % 3 for k, a in enumerate(env.agents)})
    text = env.render()
    lines = text.splitlines()
    assert lines[0].startswith("t=1/300 network_model=sinusoid")
    for k, agent in enumerate(env.possible_agents):
        line = next(x for x in lines if x.startswith(agent))
        for word in ("queue=", "battery=", "bw=", "lat=", "loss=", f"last={('local', 'edge', 'cloud')[k % 3]}"):
            assert word in line, (word, line)
    assert lines[-1].startswith("edge: uploads=")


@pytest.mark.parametrize("mode", ["ansi", "rgb_array"])
def test_rendering_changes_nothing_in_the_episode(mode):
    _, plain = play(parallel_env("network_aware"), 15, render=False)
    _, drawn = play(parallel_env("network_aware", render_mode=mode), 15)
    assert all(np.array_equal(a[k], b[k]) for a, b in zip(plain, drawn) for k in a)


def test_a_pickled_env_draws_its_own_frames():
    env = parallel_env("network_aware", render_mode="rgb_array")
    frames, _ = play(env, 2)
    copy = pickle.loads(pickle.dumps(env))
    assert copy.render().shape == (H, W, 3)


def run_script(*args: str) -> subprocess.CompletedProcess:
    return preloaded.run([sys.executable, "experiments/render.py", *args], cwd=ROOT, timeout=300)


def test_render_script_writes_a_gif_with_a_frame_per_step(tmp_path):
    out = tmp_path / "episode.gif"
    res = run_script("--policy", "onboard", "--scenario", "network_pathloss", "--seed", "3", "--set", "max_steps=6",
                     "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert f"wrote {out}: 6 frames of {W}x{H}" in res.stdout
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.size == (W, H) and gif.n_frames == 6
    assert [p.name for p in tmp_path.iterdir()] == ["episode.gif"]  # no temporary file left


def script_main():
    """``experiments/render.py``'s ``main``, run in this process (its dataclass needs the module registered)."""
    key = "render_script"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, ROOT / "experiments" / "render.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key].main


@pytest.mark.parametrize(
    "args, words",
    [
        (["--out", "episode.avi"], ["--out 'episode.avi'", ".gif or .mp4"]),
        (["--policy", "greedy"], ["--policy 'greedy'", "mmde"]),
        (["--policy", "edge,mmde"], ["give one policy"]),
        (["--scenario", "moon"], ["--scenario 'moon'", "network_pathloss"]),
        (["--fps", "0"], ["--fps 0"]),
        (["--set", "network_model=wifi"], ["network_model='wifi'", "pathloss"]),
    ],
)
def test_render_script_refuses_bad_input_in_one_line_with_exit_2(tmp_path, capsys, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        script_main()(args)
    err = capsys.readouterr()
    assert e.value.code == 2 and err.out == ""
    line = next(x for x in err.err.splitlines() if "error:" in x)
    for w in words:
        assert w in line, (w, line)
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize("absent", [("imageio_ffmpeg",), ("imageio", "imageio_ffmpeg")])
def test_render_script_without_the_video_extra_names_it_in_one_line(tmp_path, capsys, monkeypatch, absent):
    main = script_main()
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in absent else real(name, *a))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["--out", "episode.mp4"])
    line = next(x for x in capsys.readouterr().err.splitlines() if "error:" in x)
    assert e.value.code == 2
    assert "writing MP4 needs the video extra" in line and "pip install -e '.[video]'" in line
    assert ", ".join(a.replace("_", "-") for a in absent) + " not installed" in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(importlib.util.find_spec("imageio_ffmpeg") is None or importlib.util.find_spec("imageio") is None,
                    reason="needs the video extra (imageio, imageio-ffmpeg)")
def test_render_script_writes_an_mp4_with_a_frame_per_step(tmp_path):
    import imageio_ffmpeg

    out = tmp_path / "episode.mp4"
    res = run_script("--policy", "edge", "--seed", "5", "--set", "max_steps=3", "--fps", "4", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert f"wrote {out}: 3 frames of {W}x{H}" in res.stdout
    assert out.read_bytes()[4:8] == b"ftyp"  # an MP4 (ISO base media) container
    n_frames, _ = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert n_frames == 3
    assert [p.name for p in tmp_path.iterdir()] == ["episode.mp4"]  # no temporary file left


def test_render_script_refuses_in_a_subprocess_without_a_traceback():
    res = run_script("--out", "episode.avi")
    assert res.returncode == 2 and res.stdout == "" and "Traceback" not in res.stderr
    assert "render.py: error: --out 'episode.avi'" in res.stderr
