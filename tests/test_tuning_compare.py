"""hpo/compare_tuned.py and the bootstrap of fv_sb3.analysis.stats it uses: same seed, same intervals; where it writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import trim_mean
from tuning_fakes import load_script

from fv_sb3.analysis import stats

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "reports" / "hpo" / "mappo_network_aware_reward_v2" / "comparison.json"
compare_tuned = load_script("hpo/compare_tuned.py")


def _reference_ci(x: np.ndarray, stat, rng: np.random.Generator, reps: int, tails=(2.5, 97.5)) -> tuple[float, float]:
    """The percentile bootstrap written out: one row of indices per resample, the statistic row by row."""
    idx = rng.integers(0, len(x), size=(reps, len(x)))
    lo, hi = np.percentile([stat(x[i]) for i in idx], list(tails))
    return float(lo), float(hi)


def _reference_diff_ci(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, reps: int) -> tuple[float, float]:
    diffs = [a[rng.integers(0, len(a), len(a))].mean() - b[rng.integers(0, len(b), len(b))].mean() for _ in range(reps)]
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return float(lo), float(hi)


@pytest.mark.parametrize("n", [2, 5, 13])
@pytest.mark.parametrize("stat,reference", [(np.mean, np.mean), (stats.iqm_along, lambda v: trim_mean(v, 0.25))])
def test_bootstrap_ci_is_the_percentile_bootstrap_resample_by_resample(n, stat, reference):
    x = np.random.default_rng(n).normal(50, 10, size=n)
    assert stats.bootstrap_ci(x, stat, reps=1000, seed=7) == _reference_ci(x, reference, np.random.default_rng(7), 1000)


def test_bootstrap_diff_ci_is_the_difference_of_resampled_means():
    a, b = np.random.default_rng(1).normal(3, 1, 5), np.random.default_rng(2).normal(0, 1, 4)
    got = stats.bootstrap_diff_ci(a, b, reps=3000, seed=3)
    assert got == _reference_diff_ci(a, b, np.random.default_rng(3), 3000)
    assert got[0] < a.mean() - b.mean() < got[1]


def test_intervals_drawn_in_turn_from_one_generator_are_reproducible():
    x, y = np.arange(6.0), np.arange(4.0) ** 2
    g = np.random.default_rng(11)
    got = [stats.bootstrap_ci(x, np.mean, reps=500, seed=g), stats.bootstrap_diff_ci(x, y, reps=500, seed=g),
           stats.bootstrap_ci(y, stats.iqm_along, reps=500, seed=g)]
    r = np.random.default_rng(11)
    want = [_reference_ci(x, np.mean, r, 500), _reference_diff_ci(x, y, r, 500),
            _reference_ci(y, lambda v: trim_mean(v, 0.25), r, 500)]
    assert got == want
    assert got[0] != stats.bootstrap_ci(x, np.mean, reps=500, seed=g)  # the generator moved on


def test_bootstrap_ci_confidence_sets_the_percentiles():
    x = np.random.default_rng(0).normal(size=8)
    assert stats.bootstrap_ci(x, reps=2000, confidence=0.9, seed=1) == _reference_ci(
        x, np.mean, np.random.default_rng(1), 2000, tails=(5.0, 95.0))
    with pytest.raises(ValueError, match="confidence"):
        stats.bootstrap_ci(x, confidence=1.5)


def test_compare_tuned_reproduces_the_intervals_of_the_committed_comparison():
    record = json.loads(RECORD.read_text())
    got = json.loads(json.dumps(compare_tuned.compare(record["runs"], stratified=False)))
    assert list(got) == list(compare_tuned.METRICS)
    for m, d in got.items():
        assert d == {k: record["stats"][m][k] for k in d}, m  # exact: same seed, same draws, same numbers


# ---- where compare_tuned.py writes -----------------------------------------------------------------


def _fake_job(job: tuple) -> dict:
    variant, seed, run_dir, *_ = job
    base = {"tuned": 2.0, "default": 1.0}[variant] + 0.1 * seed
    vals = {m: [base + 0.01 * i for i in range(3)] for m in compare_tuned.METRICS}
    return {"variant": variant, "seed": seed, "run_dir": run_dir, "wall_s": None,
            **{m: float(np.mean(v)) for m, v in vals.items()}, "episodes": vals}


@pytest.fixture
def study_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(compare_tuned, "ROOT", tmp_path / "repo")
    monkeypatch.setattr(compare_tuned, "_job", _fake_job)
    monkeypatch.setattr(compare_tuned, "setup_process", lambda *a, **k: None)
    monkeypatch.setattr(compare_tuned, "RESAMPLES", 300)  # where the files go, not the statistics
    monkeypatch.setattr(compare_tuned, "STRATIFIED_RESAMPLES", 100)
    study = tmp_path / "reports" / "hpo" / "record"
    study.mkdir(parents=True)
    (study / "best.yaml").write_text("# Tuned by hpo/tune_reward.py: study 'record', trial 3 (x=1).\ndefault: {}\n")
    (study / "summary.md").write_text("# Optuna study `record`\n\n## Trials\n\n| state | count |\n")
    return study


def test_compare_tuned_writes_into_runs_unless_given_an_out(study_dir):
    before = {p: p.read_bytes() for p in study_dir.iterdir()}
    assert compare_tuned.main(["--study-dir", str(study_dir), "--seeds", "2"]) == 0
    assert {p: p.read_bytes() for p in study_dir.iterdir()} == before  # the study's folder untouched
    out = compare_tuned.ROOT / "runs" / "hpo" / "record"
    res = json.loads((out / "comparison.json").read_text())
    assert {r["run_dir"] for r in res["runs"]} == {str(out / "final" / v / f"seed_{s}") for v in ("tuned", "default")
                                                   for s in range(2)}
    assert (out / "comparison.md").read_text().startswith(compare_tuned.SECTION)
    assert res["info"]["trial"] == "3"


def test_compare_tuned_adds_its_section_to_the_summary_of_the_out_it_is_given(study_dir):
    for _ in range(2):  # a rerun replaces the section
        assert compare_tuned.main(["--study-dir", str(study_dir), "--out", str(study_dir), "--seeds", "2"]) == 0
    summary = (study_dir / "summary.md").read_text()
    assert summary.count(compare_tuned.SECTION) == 1 and "## Trials" in summary
    assert "Verdict" in summary and (study_dir / "comparison.json").exists()
    assert not (compare_tuned.ROOT / "runs").exists()


@pytest.mark.parametrize("flags,needle", [
    (["--best", "nope.yaml"], "--best 'nope.yaml' does not exist"),
    (["--seeds", "1"], "--seeds 1 is not allowed; allowed: an integer >= 2"),
    (["--method", "dqn"], "--method 'dqn' is not allowed"),
])
def test_compare_tuned_rejects_bad_options_before_any_work(study_dir, capsys, flags, needle):
    with pytest.raises(SystemExit) as exc:
        compare_tuned.main(["--study-dir", str(study_dir), *flags])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) <= 6
    assert not (compare_tuned.ROOT / "runs").exists()
