"""Benchmark metrics: the BARN score and the totals over runs."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

#: Outcomes a run can end with, as the service reports them (``Outcome`` values).
OUTCOMES = ("reached", "collision", "timeout", "stopped", "fault", "interrupted")


def barn_score(success: bool, time_s: float | None, optimal_time_s: float | None) -> float:
    """BARN's score of one run: ``success * optimal / clip(time, 2 optimal, 8 optimal)``.

    At most 0.5; 0 for a failed run, or when the arena has no optimal time.
    """
    if not success or time_s is None or optimal_time_s is None or optimal_time_s <= 0.0:
        return 0.0
    clipped = min(max(time_s, 2.0 * optimal_time_s), 8.0 * optimal_time_s)
    return optimal_time_s / clipped


def _mean(values: Sequence[float | None]) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return sum(finite) / len(finite) if finite else None


def aggregate(runs: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Totals over runs (each a result dict of the runner): the success rate, rates of every
    outcome, mean
    score, and means of time and path length over the successful runs, mean and worst
    minimum clearance over all runs (the true clearance, in the runner's results), and the
    mean time spent close to an obstacle per run."""
    rows = list(runs)
    n = len(rows)
    out: dict[str, Any] = {"runs": n}
    for outcome in OUTCOMES:
        out[outcome] = sum(1 for r in rows if r["outcome"] == outcome) / n if n else 0.0
    # Success is each run's own verdict (the runner's: reached, and the true pose at the goal);
    # "reached" is the outcome the service saw, by the pose the controller had.
    out["success"] = sum(1 for r in rows if r["success"]) / n if n else 0.0
    ok = [r for r in rows if r["success"]]
    out["score"] = sum(r["score"] for r in rows) / n if n else 0.0
    out["time_s"] = _mean([r["time_s"] for r in ok])
    out["path_length_m"] = _mean([r["path_length_m"] for r in ok])
    clearances = [r["min_clearance_m"] for r in rows]
    out["min_clearance_m"] = _mean(clearances)
    finite = [c for c in clearances if c is not None and math.isfinite(c)]
    out["worst_clearance_m"] = min(finite) if finite else None
    out["near_time_s"] = _mean([r.get("near_time_s") for r in rows])
    return out
