"""Does a run reproduce a committed record? Table III compared cell by cell, the learned methods against its intervals.

A **record** is a folder of reports (``reports/<scenario>/``: ``table3.csv``, ``stats.csv``), as
``experiments/ablation.py --out reports`` writes it. :func:`compare_to_record` reads a run's
``table3.csv`` beside the record's and finds the cells that differ, with both values and the
difference. For the learned methods (rows with training seeds), it also checks whether the run's
IQM of episode reward and of completion lies inside the record's 95% stratified-bootstrap confidence
interval of the IQM (``stats.csv``'s ``iqm_low`` / ``iqm_high``): the interval the record states,
compared with the statistic it is for.

The **verdict** (:attr:`RecordCheck.verdict`), one line first (:meth:`RecordCheck.summary`):

- ``reproduced``: every cell both tables hold is the same, as written;
- ``consistent``: the heuristic rows are identical (the simulator is the same) and every learned IQM lies
  inside the record's interval, while some learned cells differ in their floats: what another kind of
  CPU gives in the fast math mode (:mod:`fv_sb3.machine`); the line names both machines;
- ``NOT consistent``: a heuristic cell differs, or a learned IQM lies outside the record's interval;
- ``not comparable``: the run and the record were made with other budgets, episodes, seeds or math
  modes (their ``runs/*/result.json`` settings), so their cells say nothing of each other: no cell is
  compared, and the line names the differences, e.g. ``not comparable: budget 2 048 vs 200 000 env steps``
  (or ``no row in common``, when the record holds none of the run's methods).

:meth:`RecordCheck.markdown` gives the detail, cell by cell, for a file beside the tables.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fv_sb3.inputs import InputError, read_json

__all__ = ["CellDiff", "IntervalCheck", "RecordCheck", "VERDICTS", "compare_to_record", "describe_machine",
           "protocol_differences", "read_csv_rows", "study_machine", "study_protocol", "study_results"]

VERDICTS = ("reproduced", "consistent", "NOT consistent", "not comparable")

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
    compared: list[str] = field(default_factory=list)
    """the methods both tables hold"""
    learned: set[str] = field(default_factory=set)
    """those of them with training seeds (the others are heuristics)"""
    protocol_differs: list[str] = field(default_factory=list)
    """how the run's budget, episodes, seeds or math mode differ from the record's, e.g. ``budget 2 048 vs 200 000 env steps``"""
    run_machine: str = "an unrecorded machine"
    record_machine: str = "an unrecorded machine"

    @property
    def identical(self) -> bool:
        """Every cell both tables hold is the same, as written."""
        return not self.differ and not self.columns_differ

    @property
    def heuristic_differ(self) -> list[CellDiff]:
        return [d for d in self.differ if d.method not in self.learned]

    @property
    def outside(self) -> list[IntervalCheck]:
        return [c for c in self.intervals if not c.inside]

    @property
    def verdict(self) -> str:
        """One of :data:`VERDICTS` (the module docstring says when)."""
        if self.protocol_differs:
            return "not comparable"
        if self.identical:
            return "reproduced"
        if self.columns_differ or self.heuristic_differ or self.outside:
            return "NOT consistent"
        return "consistent"

    def summary(self, detail: str | Path | None = None) -> str:
        """The verdict in one line, naming the file of the detail if given."""
        where = f"; detail in {detail}" if detail is not None else ""
        heur = [m for m in self.compared if m not in self.learned]
        differing = {d.method for d in self.differ}
        heur_same = len([m for m in heur if m not in differing])
        learned_in = len([c for c in self.intervals if c.inside])
        if self.verdict == "not comparable":
            body = "; ".join(self.protocol_differs)
            return f"record check: not comparable: {body} (the record {self.record} is of another protocol; no cell compared{where})"
        if self.verdict == "reproduced":
            return f"record check: reproduced ({self.cells} of {self.cells} cells identical{where})"
        parts = [f"heuristics {heur_same}/{len(heur)} identical",
                 f"learned IQMs {learned_in}/{len(self.intervals)} inside the record's 95% CIs",
                 f"{len(self.differ)} of {self.cells} cells differ"]
        if self.columns_differ:
            parts.append(f"columns in only one table: {', '.join(self.columns_differ)}")
        machines = f"record made on {self.record_machine}, this run on {self.run_machine}"
        return f"record check: {self.verdict} ({'; '.join(parts)}; {machines}{where})"

    def lines(self) -> list[str]:
        """The comparison in plain lines: the verdict, then the differing cells by method, then the intervals."""
        out = [self.summary()]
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

    def markdown(self, command: str | None = None) -> str:
        """The detail as a Markdown page (``record_check.md``): the verdict, the machines, every differing cell."""
        head = [f"# Record check: {self.verdict}", "", self.summary(), "",
                f"- run: `{self.run}` on {self.run_machine}", f"- record: `{self.record}` on {self.record_machine}"]
        if command:
            head.append(f"- made by: `{command}`")
        body = ["", "```", *self.lines()[1:], "```", ""] if len(self.lines()) > 1 else [""]
        return "\n".join(head + body)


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
    check.compared = [m for m in new if m in old]
    check.learned = {m for m in check.compared if (_number(new[m].get("seeds", "")) or 0) > 0}
    if not check.compared:  # e.g. the variant rows' study against the default record: no row to judge
        check.protocol_differs = ["no row in common"]
        return check
    compared = set(check.compared)
    run_results, record_results = study_results(run, compared), study_results(record, compared)
    check.protocol_differs = protocol_differences(study_protocol(run_results), study_protocol(record_results), new, old)
    check.run_machine = study_machine(run_results, check.learned)
    check.record_machine = study_machine(record_results, check.learned)
    if check.protocol_differs:  # the cells of another protocol say nothing of each other: none is compared
        return check
    for m in check.compared:
        for c in columns:
            check.cells += 1
            if new[m][c] != old[m][c]:
                check.differ.append(CellDiff(m, c, new[m][c], old[m][c]))
    if (run / "stats.csv").is_file() and (record / "stats.csv").is_file():
        new_s = read_csv_rows(run / "stats.csv", ("metric", "method"))
        old_s = read_csv_rows(record / "stats.csv", ("metric", "method"))
        for m in (m for m in check.compared if m in check.learned):
            for metric in INTERVAL_METRICS:
                a, b = new_s.get((metric, m)), old_s.get((metric, m))
                vals = [_number(x) for x in ((a or {}).get("iqm"), (b or {}).get("iqm_low"), (b or {}).get("iqm_high"))]
                if all(v is not None for v in vals):
                    check.intervals.append(IntervalCheck(m, metric, *vals))  # type: ignore[arg-type]
    return check


def study_results(folder: str | Path, methods: set[str]) -> list[dict[str, Any]]:
    """The readable ``runs/*/result.json`` of a study folder whose method is among ``methods`` (each with its
    folder as ``_folder``), read once for :func:`study_protocol` and :func:`study_machine`."""
    out = []
    for path in sorted(Path(folder).glob("runs/*/result.json")):
        try:
            data = read_json(path, str(path), "a job's result")
        except InputError:
            continue
        job = data.get("job") if isinstance(data, dict) else None
        if isinstance(job, dict) and job.get("method") in methods:
            data["_folder"] = path.parent
            out.append(data)
    return out


def study_protocol(results: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, set[Any]]]:
    """Per learned method of a study's :func:`study_results`: the budgets (``env_steps``) and math modes its train
    results were made with (their settings; a budget a result does not record is absent)."""
    out: dict[str, dict[str, set[Any]]] = {}
    for data in results:
        recorded = data.get("settings")
        st: dict[str, Any] = recorded if isinstance(recorded, dict) else {}
        if data["job"].get("kind") != "train":
            continue
        p = out.setdefault(str(data["job"]["method"]), {"env_steps": set(), "math_mode": set()})
        if st.get("env_steps") is not None:
            p["env_steps"].add(st["env_steps"])
        p["math_mode"].add(st.get("math_mode", "fast"))
    return out


def _grouped(value: Any) -> str:
    """A whole number with its thousands apart (``200 000``), as the record check's line writes budgets."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return str(value)
    return f"{int(number):,}".replace(",", " ") if number.is_integer() else str(value)


def _values(vals: set[Any]) -> str:
    return ",".join(_grouped(v) for v in sorted(vals))


_PROTOCOL_TEXT = {"env_steps": ("budget", " env steps"), "math_mode": ("math mode", "")}
_TABLE_PROTOCOL = {"seeds": "seeds", "episodes": "episodes"}
"""Table III's columns of the protocol: training seeds, and episodes per seed (per heuristic)."""


def protocol_differences(run: Mapping[str, Mapping[str, set[Any]]], record: Mapping[str, Mapping[str, set[Any]]],
                         run_rows: Mapping[str, Mapping[str, str]] | None = None,
                         record_rows: Mapping[str, Mapping[str, str]] | None = None) -> list[str]:
    """How a run's protocol differs from the record's, for the methods both hold: budgets and math modes of two
    :func:`study_protocol`, seeds and episodes of two Table III (``*_rows``), e.g. ``budget 2 048 vs 200 000 env steps``."""
    found: dict[str, None] = {}
    run_rows, record_rows = run_rows or {}, record_rows or {}
    for m in (m for m in run_rows if m in record_rows):
        for col, name in _TABLE_PROTOCOL.items():
            cell, recorded = run_rows[m].get(col), record_rows[m].get(col)
            if cell is not None and recorded is not None and cell != recorded:
                found[f"{name} {_grouped(cell)} vs {_grouped(recorded)}"] = None
    for m in (m for m in run if m in record):
        for key, (name, unit) in _PROTOCOL_TEXT.items():
            a, b = run[m].get(key, set()), record[m].get(key, set())
            if a and b and a != b:
                found[f"{name} {_values(a)} vs {_values(b)}{unit}"] = None
    return list(found)


def describe_machine(info: Mapping[str, Any] | None) -> str:
    """A machine of :func:`fv_sb3.machine.machine_info` in a few words (CPU, torch's ISA, the math mode)."""
    if not info or not isinstance(info.get("cpu"), Mapping):
        return "an unrecorded machine"
    cpu = info["cpu"]
    return (f"{cpu.get('model_name', 'unknown CPU')} ({cpu.get('vendor')} family {cpu.get('family')} model {cpu.get('model')}; "
            f"torch {info.get('torch_cpu_capability')}; {info.get('math_mode', 'fast')} math)")


def study_machine(results: Sequence[Mapping[str, Any]], methods: set[str]) -> str:
    """The machine(s) the results of ``methods`` among a study's :func:`study_results` were made on, described."""
    seen: dict[str, None] = {}
    for data in (d for d in results if d["job"].get("method") in methods):
        info = data.get("machine")
        if not isinstance(info, Mapping):
            try:
                info = json.loads((data["_folder"] / "train" / "versions.json").read_text(encoding="utf-8")).get("machine")
            except (OSError, ValueError, AttributeError):
                info = None
        seen[describe_machine(info)] = None
    return " and ".join(seen) or "an unrecorded machine"
