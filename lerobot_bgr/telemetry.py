"""One record per env and step: what BGR saw and decided, for rerun, plots and eval reports."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path


@dataclass(frozen=True)
class StepRecord:
    """What BGR saw and did for one env at one control step.

    ``delta_upper_bound`` is NaN until the monitor holds k steps of the current attempt; ``chosen_candidate``
    is -1 and ``min_distance`` NaN at steps where no chunk was sampled (mid-chunk or recovering);
    ``min_distance`` is the chosen chunk's squared clearance from the avoidance set (inf when it is empty).
    """

    env_index: int
    step: int
    value_mean: float
    delta_upper_bound: float
    threshold: float
    triggered: bool
    recovering: bool
    chosen_candidate: int = -1
    min_distance: float = math.nan
    num_avoid: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def records_to_columns(records: list[StepRecord]) -> dict[str, list]:
    """Column-wise view (one list per field), the shape plots and dataframes want."""
    return {f.name: [getattr(r, f.name) for r in records] for f in fields(StepRecord)}


def write_jsonl(records: list[StepRecord], path: str | Path) -> None:
    """One JSON object per line; NaN and inf are written as Python's ``json`` writes them (NaN, Infinity)."""
    with open(path, "w") as f:
        for r in records:
            f.write(json.dumps(r.to_dict()) + "\n")


def read_jsonl(path: str | Path) -> list[StepRecord]:
    with open(path) as f:
        return [StepRecord(**json.loads(line)) for line in f if line.strip()]
