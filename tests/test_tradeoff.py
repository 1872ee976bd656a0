"""The completion-vs-battery report: dominance at its two strengths, the learned front, the files built from a
study's results byte for byte, and the script's option errors."""

from __future__ import annotations

from pathlib import Path

import pytest
from tuning_fakes import load_script

from fv_sb3.analysis.tradeoff import (
    KPIS,
    build_tradeoff_report,
    dominance,
    learned_front,
    shortfall,
    tradeoff_table,
    training_curves,
)

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "reports"


def _row(method: str, kind: str, completion: float, on_time: float, battery: float, half: float = 1.0) -> dict:
    row = {"method": method, "kind": kind, "seeds": 5 if kind == "learned" else 0, "episodes": 50 if kind == "learned" else 30}
    for k, v in zip(KPIS, (completion, on_time, battery)):
        row.update({k: v, f"{k}_low": v - half, f"{k}_high": v + half})
    return row


def test_dominance_separates_clear_wins_from_wins_by_the_means():
    rows = [
        _row("mmde", "heuristic", 50, 49, 73),
        _row("far", "learned", 55, 54, 70),    # every interval clears mmde's
        _row("near", "learned", 51, 50, 72),   # better means, overlapping intervals
        _row("hungry", "learned", 60, 60, 90),  # more completion on more battery: not a dominance
    ]
    (d,) = dominance(rows)
    assert d["separated"] == ["far"] and d["by_means"] == ["near"]
    assert shortfall(rows[3], rows[0]) == pytest.approx(17.0) and shortfall(rows[1], rows[0]) < 0
    assert learned_front(rows) == ["far", "hungry"]  # near is dominated by far


def test_an_undominated_heuristic_gets_its_nearest_learned_row():
    rows = [_row("onboard", "heuristic", 65.7, 65.7, 99.7), _row("a", "learned", 60.5, 60.3, 91.4),
            _row("b", "learned", 43.6, 43.1, 65.0)]
    (d,) = dominance(rows)
    assert d["separated"] == [] and d["by_means"] == [] and d["nearest"] == "a"
    assert d["shortfall"] == pytest.approx(5.4)


def test_the_report_of_the_record_is_rebuilt_byte_for_byte(tmp_path):
    a = build_tradeoff_report(RECORD, tmp_path / "a", "paper_network_aware", reps=200)
    b = build_tradeoff_report(RECORD, tmp_path / "b", "paper_network_aware", reps=200, figure=False)
    assert a["csv"].read_bytes() == b["csv"].read_bytes() and a["md"].read_text() == b["md"].read_text()
    text = a["md"].read_text()
    assert "| Onboard-Only `onboard` | 65.7 [" in text and "The learned Pareto front" in text
    assert a["png"].stat().st_size > 10_000



@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenario", "moon"], "--scenario 'moon' is not allowed"),
        (["--from", "{t}"], "holds no study of paper_network_aware"),
        (["--bootstrap-reps", "0"], "--bootstrap-reps 0"),
        (["--from", "{t}", "--scenario", "easy"], "holds no study of easy"),
    ],
)
def test_bad_options_are_refused(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        load_script("experiments/tradeoff.py").main([a.format(t=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and len(err.strip().splitlines()) == 3


def test_the_held_out_curves_read_each_rows_own_runs_and_report_long_budgets(tmp_path):
    runs = tmp_path / "paper_network_aware" / "runs"
    header = "env_steps,completion_rate,battery_usage\n"
    for folder, rows in {"mappo_s0": [(200_000, 40, 60)], "mappo_s1": [(200_000, 44, 64)],
                         "mappo+long_s0": [(200_000, 41, 61), (1_000_000, 50, 70), (2_000_000, 52, 71)]}.items():
        (runs / folder / "train").mkdir(parents=True)
        (runs / folder / "train" / "eval.csv").write_text(header + "".join(f"{s},{c},{b}\n" for s, c, b in rows))
    curves = training_curves(tmp_path, "paper_network_aware", ["mappo", "mappo+long"])
    assert curves["mappo"] == {"steps": [200_000], "seeds": 2, "completion_rate": [42.0], "battery_usage": [62.0]}
    assert curves["mappo+long"]["steps"] == [200_000, 1_000_000, 2_000_000]
    rows = [{**_row("mmde", "heuristic", 50, 49, 73), "pareto": False}, {**_row("mappo", "learned", 42, 41, 62), "pareto": True}]
    text = tradeoff_table(rows, "paper_network_aware", curves)
    assert "| MARL (FieldVision, MAPPO) [long] `mappo+long` | 41.0 / 61.0 |  | 50.0 / 70.0 | 52.0 / 71.0 |" in text
    assert "`mappo` | 42.0 / 62.0" not in text  # a row that stopped at the paper's budget has no line there
