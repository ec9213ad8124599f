"""Distributions over a feature store, streamed row group by row group in bounded memory.

For each agent (A and B, each in its own frame) :func:`store_stats` collects:

- ``agents_present``: agent polylines with a track (the agent itself, its partner, surrounding agents; of O+1);
- ``valid_lanes``: future lanes found (of P); ``valid_goals``: valid goal candidates (of K = P * G);
- ``lane_fallback``: how often the virtual straight lane was used (a rate);
- ``future_length_m``: path length of the true future, from the current position through every valid
  future point (gaps are bridged);
- ``speed_mps``: speed at the current step (``|velocity_xy|``);
- ``future_mean_speed_mps``: ``future_length_m`` over the time to the last valid future step, at the
  10 Hz every supported dataset uses (:data:`SAMPLE_PERIOD_S`);
- ``endpoint_to_candidate_m``: distance from the true endpoint (last valid future point) to the nearest
  valid candidate, recomputed from ``goal_xy``. On a covered lane it is at most half the spacing plus the
  lateral offset; large values mean the futures leave the 6 lanes or run past G * spacing.

Every metric is a fixed-bin :class:`Histogram` (integer bins for counts, fine bins for metres and m/s),
so memory does not grow with the store; percentiles are read from the bins (exact for counts, to a bin
width otherwise), and the minimum, maximum and mean are exact.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.schema import AGENT_COLUMNS, StoreDims, decode_batch

SAMPLE_PERIOD_S: Final = 0.1
"""Time between steps: every dataset this project reads is at 10 Hz (SPEC section 2)."""

PERCENTILES: Final = (50.0, 90.0, 95.0, 99.0)

AGENT_STATS_FIELDS: Final = (
    "agent_track_ids",
    "lane_valid",
    "goal_xy",
    "goal_valid",
    "future_xy",
    "future_valid",
    "velocity_xy",
    "lane_fallback",
)
"""The agent fields :func:`store_stats` reads (nested column selection: nothing else is decoded)."""


@dataclass
class Histogram:
    """A fixed-bin histogram that accumulates values in bounded memory.

    Bins are ``[lo + i * width, lo + (i + 1) * width)``; values below ``lo`` or at or above ``hi`` count in
    ``underflow`` / ``overflow`` (and still in the exact min, max and mean). ``integer`` histograms have
    unit bins centred on integers and give exact percentiles.
    """

    name: str
    unit: str
    lo: float
    hi: float
    width: float
    integer: bool = False
    counts: np.ndarray = field(init=False, repr=False)
    underflow: int = 0
    overflow: int = 0
    n: int = 0
    total: float = 0.0
    min: float = float("inf")
    max: float = float("-inf")

    def __post_init__(self) -> None:
        self.counts = np.zeros(int(round((self.hi - self.lo) / self.width)), dtype=np.int64)

    @classmethod
    def for_counts(cls, name: str, max_count: int, unit: str = "") -> Histogram:
        """Unit bins for integer values 0 .. max_count."""
        return cls(name, unit, -0.5, max_count + 0.5, 1.0, integer=True)

    @property
    def edges(self) -> np.ndarray:
        return self.lo + self.width * np.arange(len(self.counts) + 1)

    def add(self, values: np.ndarray) -> None:
        """Accumulate finite values (NaN and Inf are ignored)."""
        v = np.asarray(values, dtype=np.float64).ravel()
        v = v[np.isfinite(v)]
        if not v.size:
            return
        self.n += int(v.size)
        self.total += float(v.sum())
        self.min = min(self.min, float(v.min()))
        self.max = max(self.max, float(v.max()))
        idx = np.floor((v - self.lo) / self.width).astype(np.int64)
        self.underflow += int((idx < 0).sum())
        self.overflow += int((idx >= len(self.counts)).sum())
        inside = idx[(idx >= 0) & (idx < len(self.counts))]
        self.counts += np.bincount(inside, minlength=len(self.counts))

    @property
    def mean(self) -> float | None:
        return self.total / self.n if self.n else None

    def percentile(self, q: float) -> float | None:
        """The q-th percentile (0..100): exact for integer bins, else linear within the bin.

        A percentile that falls in the underflow or overflow reads as the exact min or max.
        """
        if not self.n:
            return None
        rank = q / 100.0 * self.n
        if rank <= self.underflow:
            return self.min
        cum = self.underflow + np.cumsum(self.counts)
        i = int(np.searchsorted(cum, rank, side="left"))
        if i >= len(self.counts):
            return self.max
        if self.integer:
            return float(self.lo + (i + 0.5) * self.width)
        before = cum[i] - self.counts[i]
        frac = (rank - before) / self.counts[i] if self.counts[i] else 0.0
        value = self.lo + (i + frac) * self.width
        return float(min(max(value, self.min), self.max))

    def fraction_at_most(self, threshold: float) -> float | None:
        """Fraction of values <= threshold, to a bin (exact where threshold is a bin edge)."""
        if not self.n:
            return None
        i = int(np.clip(np.floor((threshold - self.lo) / self.width + 1e-9), 0, len(self.counts)))
        below = self.underflow + int(self.counts[:i].sum())
        if i == len(self.counts) and threshold >= self.max:
            below += self.overflow
        return below / self.n

    def summary(self) -> dict[str, Any]:
        """n, mean, min, percentiles, max (None where empty)."""
        out: dict[str, Any] = {"n": self.n, "mean": self.mean,
                               "min": self.min if self.n else None}
        for q in PERCENTILES:
            out[f"p{q:g}"] = self.percentile(q)
        out["max"] = self.max if self.n else None
        return out


@dataclass
class AgentStats:
    """Histograms of one agent role (``agent_a`` or ``agent_b``); see the module docstring."""

    role: str
    agents_present: Histogram
    valid_lanes: Histogram
    valid_goals: Histogram
    future_length_m: Histogram
    speed_mps: Histogram
    future_mean_speed_mps: Histogram
    endpoint_to_candidate_m: Histogram
    samples: int = 0
    fallback: int = 0
    with_endpoint: int = 0
    endpoint_without_candidate: int = 0

    @classmethod
    def empty(cls, role: str, dims: StoreDims) -> AgentStats:
        return cls(
            role=role,
            agents_present=Histogram.for_counts("agents present", dims.num_agents),
            valid_lanes=Histogram.for_counts("valid lanes", dims.num_lanes),
            valid_goals=Histogram("valid goal candidates", "", -0.5, dims.num_goals + 0.5, 1.0, integer=True),
            future_length_m=Histogram("future length", "m", 0.0, 500.0, 0.05),
            speed_mps=Histogram("speed at the current step", "m/s", 0.0, 80.0, 0.01),
            future_mean_speed_mps=Histogram("mean future speed", "m/s", 0.0, 80.0, 0.01),
            endpoint_to_candidate_m=Histogram("true endpoint to nearest candidate", "m", 0.0, 200.0, 0.01),
        )

    @property
    def histograms(self) -> dict[str, Histogram]:
        return {
            "agents_present": self.agents_present,
            "valid_lanes": self.valid_lanes,
            "valid_goals": self.valid_goals,
            "future_length_m": self.future_length_m,
            "speed_mps": self.speed_mps,
            "future_mean_speed_mps": self.future_mean_speed_mps,
            "endpoint_to_candidate_m": self.endpoint_to_candidate_m,
        }

    @property
    def fallback_rate(self) -> float | None:
        return self.fallback / self.samples if self.samples else None

    def add(self, arrays: Mapping[str, np.ndarray], dims: StoreDims) -> None:
        """Accumulate one decoded row group (``{role}.{field}`` arrays with a leading row axis)."""

        def get(name: str) -> np.ndarray:
            return arrays[f"{self.role}.{name}"]

        n = len(get("lane_valid"))
        self.samples += n
        self.fallback += int(get("lane_fallback").sum())
        ids = get("agent_track_ids")
        self.agents_present.add((ids != "").sum(axis=1))
        self.valid_lanes.add(get("lane_valid").sum(axis=1))
        goal_xy, goal_valid = get("goal_xy"), get("goal_valid")
        self.valid_goals.add(goal_valid.sum(axis=1))
        self.speed_mps.add(np.linalg.norm(get("velocity_xy"), axis=1))

        fut_xy, fut_valid = get("future_xy").astype(np.float64), get("future_valid")
        has = fut_valid.any(axis=1)
        if not has.any():
            return
        xy, valid = fut_xy[has], fut_valid[has]
        m, t = valid.shape
        pts = np.concatenate([np.zeros((m, 1, 2)), xy], axis=1)  # the current position is the origin
        ok = np.concatenate([np.ones((m, 1), dtype=bool), valid], axis=1)
        last = np.maximum.accumulate(np.where(ok, np.arange(t + 1), 0), axis=1)  # forward-fill over gaps
        filled = np.take_along_axis(pts, last[:, :, None], axis=1)
        length = np.linalg.norm(np.diff(filled, axis=1), axis=2).sum(axis=1)
        last_step = t - 1 - np.argmax(valid[:, ::-1], axis=1)  # index of the last valid future step
        self.future_length_m.add(length)
        self.future_mean_speed_mps.add(length / ((last_step + 1) * SAMPLE_PERIOD_S))

        endpoint = xy[np.arange(m), last_step]  # (m, 2)
        gv = goal_valid[has]
        d = np.linalg.norm(goal_xy[has].astype(np.float64) - endpoint[:, None, :], axis=2)
        d = np.where(gv, d, np.inf)
        nearest = d.min(axis=1)
        self.with_endpoint += m
        self.endpoint_without_candidate += int((~np.isfinite(nearest)).sum())
        self.endpoint_to_candidate_m.add(nearest)

    def to_dict(self, dims: StoreDims) -> dict[str, Any]:
        d = self.endpoint_to_candidate_m
        coverage = {
            f"within_{thr:g}_m": d.fraction_at_most(thr)
            for thr in (0.5 * dims.goal_spacing_m, 1.0, 2.0)
        }
        return {
            "samples": self.samples,
            "fallback_rate": self.fallback_rate,
            "with_endpoint": self.with_endpoint,
            "endpoint_without_candidate": self.endpoint_without_candidate,
            "endpoint_coverage": coverage,
            **{name: h.summary() for name, h in self.histograms.items()},
        }


@dataclass
class StoreStats:
    """Per-agent statistics of a whole store."""

    path: str
    dims: StoreDims
    num_samples: int
    with_future: int
    agents: dict[str, AgentStats]

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "num_samples": self.num_samples,
            "with_future": self.with_future,
            "goal_spacing_m": self.dims.goal_spacing_m,
            "sample_period_s": SAMPLE_PERIOD_S,
            "agents": {role: s.to_dict(self.dims) for role, s in self.agents.items()},
        }


def stats_columns() -> list[str]:
    """Dotted column paths read by :func:`store_stats` (Parquet reads only these leaves)."""
    return ["has_future"] + [f"{role}.{name}" for role in AGENT_COLUMNS for name in AGENT_STATS_FIELDS]


def store_stats(store: FeatureStore, on_row_group: Callable[[int], None] | None = None) -> StoreStats:
    """Stream every row group of ``store`` (only :func:`stats_columns`) into :class:`StoreStats`.

    Args:
        on_row_group: progress callback, called with the rows of each row group read.
    """
    dims = store.dims
    agents = {role: AgentStats.empty(role, dims) for role in AGENT_COLUMNS}
    num = with_future = 0
    columns = stats_columns()
    for ref in store.row_groups():
        arrays = decode_batch(store.read_row_group(ref, columns))
        num += ref.num_rows
        with_future += int(arrays["has_future"].sum())
        for s in agents.values():
            s.add(arrays, dims)
        if on_row_group is not None:
            on_row_group(ref.num_rows)
    return StoreStats(str(store.path), dims, num, with_future, agents)


__all__ = ["PERCENTILES", "SAMPLE_PERIOD_S", "AgentStats", "Histogram", "StoreStats", "stats_columns", "store_stats"]
