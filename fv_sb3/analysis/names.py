"""The names of Table III's rows: the paper's for its methods, and those of configuration rows."""

from __future__ import annotations

from fv_sb3.study.jobs import CONFIG_MARK, base_method

__all__ = ["DISPLAY", "display_name"]

DISPLAY = {
    "onboard": "Onboard-Only", "edge": "Edge-Only", "cloud": "Cloud-Only", "random": "Random",
    "round_robin": "Round-Robin", "latency_greedy": "Latency-Greedy", "mmde": "Multi-Metric",
    "mmde_bw": "Multi-Metric (BW)", "mmde_urgent": "Multi-Metric (Urgent)", "ippo": "Single-Agent PPO",
    "cppo": "Centralized PPO", "mappo": "MARL (FieldVision, MAPPO)",
    "mappo_masked": "MAPPO + action mask (ours)", "mappo_lstm": "MAPPO + LSTM (ours)",
    "planner": "Planner (rollout of MMDE, planning)", "oracle": "Oracle (knows the future, planning)",
}

def display_name(method: str) -> str:
    """A row's name in the tables: the paper's for its methods, ``<method's> [NAME]`` for a configuration row
    ``<method>+NAME``, the row name itself otherwise."""
    if CONFIG_MARK not in method:
        return DISPLAY.get(method, method)
    base = base_method(method)
    return DISPLAY.get(base, base) + f" [{method[len(base) + len(CONFIG_MARK):]}]"
