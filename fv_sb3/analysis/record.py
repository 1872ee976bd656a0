"""Does a run reproduce a committed record? Table III compared cell by cell, the learned methods against its intervals.

A **record** is a folder of reports (``reports/<scenario>/``: ``table3.csv``, ``stats.csv``), as
``experiments/ablation.py --out reports`` writes it. :func:`compare_to_record` reads a run's
``table3.csv`` beside the record's and says either "identical" (every cell of every method both hold,
as written) or which cells differ, with both values and the difference. For the learned methods
(rows with training seeds), it also says whether the run's IQM of episode reward and of completion
lies inside the record's 95% stratified-bootstrap confidence interval of the IQM (``stats.csv``'s
``iqm_low`` / ``iqm_high``): the interval the record states, compared with the statistic it is for.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["CellDiff", "IntervalCheck", "RecordCheck", "compare_to_record", "read_csv_rows"]

INTERVAL_METRICS = ("episode_reward", "completion_rate")
"""The metrics of ``stats.csv`` whose interval a learned method's new value is checked against."""


def read_csv_rows(path: str | Path, key: str | tuple[str, ...] = "method") -> dict[Any, dict[str, str]]:
    """Rows of a CSV as written (strings), by the value of column ``key`` (or a tuple of columns)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    if isinstance(key, str):
        return {r[key]: r for r in rows}
    return {tuple(r[k] for k in key): r for r in rows}


def _number(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class CellDiff:
    """One Table III cell that differs from the record."""

    method: str
    column: str
    new: str
    recorded: str

    @property
    def delta(self) -> float | None:
        """new - recorded, when both are numbers."""
        a, b = _number(self.new), _number(self.recorded)
        return None if a is None or b is None else a - b

    def text(self) -> str:
        d, by = self.delta, ""
        if d is not None:
            rec = float(self.recorded)
            by = f", {d:+.6g}" + (f", {d / abs(rec):+.2%}" if rec else "")
        return f"{self.column} {self.new or '(empty)'} (record {self.recorded or '(empty)'}{by})"


@dataclass(frozen=True)
class IntervalCheck:
    """A learned method's new IQM of one metric against the record's 95% CI of the IQM."""

    method: str
    metric: str
    value: float
    low: float
    high: float

    @property
    def inside(self) -> bool:
        return self.low <= self.value <= self.high

    def text(self) -> str:
        where = "inside" if self.inside else "OUTSIDE"
        return f"{self.method} {self.metric}: IQM {self.value:.4g} {where} [{self.low:.4g}, {self.high:.4g}]"


@dataclass
class RecordCheck:
    """The comparison of one scenario's run with its record."""

    run: Path
    record: Path
    cells: int = 0
    """cells compared (methods in both tables x columns in both)"""
    differ: list[CellDiff] = field(default_factory=list)
    only_record: list[str] = field(default_factory=list)
    """methods of the record this run does not have (not in its grid)"""
    only_run: list[str] = field(default_factory=list)
    """methods of this run the record does not have"""
    columns_differ: list[str] = field(default_factory=list)
    """columns present in only one of the two tables"""
    intervals: list[IntervalCheck] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        """Every cell both tables hold is the same, as written."""
        return not self.differ and not self.columns_differ

    def lines(self) -> list[str]:
        """The comparison in plain lines: a verdict, then the differing cells by method, then the intervals."""
        where = f"{self.record / 'table3.csv'}"
        methods = len({d.method for d in self.differ})
        head = (f"record check against {where}: identical ({self.cells} cells)" if self.identical else
                f"record check against {where}: {len(self.differ)} of {self.cells} cells differ, in {methods} "
                f"method{'s' if methods != 1 else ''}")
        out = [head]
        if self.only_record:
            out.append(f"  not in this run (not in its grid): {', '.join(self.only_record)}")
        if self.only_run:
            out.append(f"  not in the record: {', '.join(self.only_run)}")
        if self.columns_differ:
            out.append(f"  columns in only one of the tables: {', '.join(self.columns_differ)}")
        by_method: dict[str, list[CellDiff]] = {}
        for d in self.differ:
            by_method.setdefault(d.method, []).append(d)
        for m, diffs in by_method.items():
            out.append(f"  {m}: " + "; ".join(d.text() for d in diffs))
        if self.intervals and not self.identical:
            out.append("  learned methods against the record's 95% stratified-bootstrap CI of the IQM (stats.csv):")
            out += [f"    {c.text()}" for c in self.intervals]
        return out


def compare_to_record(run: str | Path, record: str | Path) -> RecordCheck | None:
    """Compare the run's ``table3.csv`` (and ``stats.csv``) in folder ``run`` with the record's in ``record``.

    :return: None when either folder has no ``table3.csv``
    """
    run, record = Path(run), Path(record)
    if not (run / "table3.csv").is_file() or not (record / "table3.csv").is_file():
        return None
    new, old = read_csv_rows(run / "table3.csv"), read_csv_rows(record / "table3.csv")
    check = RecordCheck(run, record)
    check.only_record = [m for m in old if m not in new]
    check.only_run = [m for m in new if m not in old]
    new_cols = list(next(iter(new.values()), {}))
    old_cols = list(next(iter(old.values()), {}))
    check.columns_differ = [c for c in dict.fromkeys([*new_cols, *old_cols]) if c not in new_cols or c not in old_cols]
    columns = [c for c in new_cols if c in old_cols and c != "method"]
    for m in (m for m in new if m in old):
        for c in columns:
            check.cells += 1
            if new[m][c] != old[m][c]:
                check.differ.append(CellDiff(m, c, new[m][c], old[m][c]))
    if (run / "stats.csv").is_file() and (record / "stats.csv").is_file():
        new_s = read_csv_rows(run / "stats.csv", ("metric", "method"))
        old_s = read_csv_rows(record / "stats.csv", ("metric", "method"))
        for m in (m for m in new if m in old and (_number(new[m].get("seeds", "")) or 0) > 0):
            for metric in INTERVAL_METRICS:
                a, b = new_s.get((metric, m)), old_s.get((metric, m))
                vals = [_number(x) for x in ((a or {}).get("iqm"), (b or {}).get("iqm_low"), (b or {}).get("iqm_high"))]
                if all(v is not None for v in vals):
                    check.intervals.append(IntervalCheck(m, metric, *vals))  # type: ignore[arg-type]
    return check
