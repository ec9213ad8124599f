"""Typed configuration and summary of a ``cgtp-synth`` run."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, unique
from pathlib import Path
from typing import Final

from cgtp_data.errors import ConfigError
from cgtp_data.synth.road_network import MapSize
from cgtp_data.synth.scenarios import JUNCTION_ONLY, InteractionKind

NUM_STEPS: Final = 50
T_OBS: Final = 20
MAX_SCENES: Final = 10_000_000
DEFAULT_JUNCTION_RATIO: Final = 0.5


HIDDEN_PREFIX: Final = "hidden-"


@unique
class KindChoice(Enum):
    """``--kind``: one interaction kind, or ``mixed`` (each scene draws one).

    The ``hidden-*`` kinds are the hidden-intention scenes (``cgtp_data.synth.hidden``): B decides
    after the observation window; ``mixed-hidden`` draws one of them per scene.
    """

    CUT_IN = "cut-in"
    YIELD = "yield"
    MERGE = "merge"
    LEFT_TURN = "left-turn"
    MIXED = "mixed"
    HIDDEN_CUT_IN = "hidden-cut-in"
    HIDDEN_YIELD = "hidden-yield"
    HIDDEN_MERGE = "hidden-merge"
    HIDDEN_LEFT_TURN = "hidden-left-turn"
    MIXED_HIDDEN = "mixed-hidden"

    @property
    def hidden(self) -> bool:
        """A hidden-intention kind."""
        return self is KindChoice.MIXED_HIDDEN or self.value.startswith(HIDDEN_PREFIX)

    def kinds(self) -> tuple[InteractionKind, ...]:
        if self in (KindChoice.MIXED, KindChoice.MIXED_HIDDEN):
            return tuple(InteractionKind)
        return (InteractionKind(self.value.removeprefix(HIDDEN_PREFIX)),)


@dataclass(frozen=True)
class SynthConfig:
    """What to generate.

    Attributes:
        out_dir: output folder (layout in ``cgtp_data.datasets.synthetic.sidecar``).
        num_scenes: number of scenes (>= 1).
        seed: run seed; scene ``i`` draws from ``SeedSequence(seed, spawn_key=(i,))``.
        kind: interaction kind, or mixed.
        junction_ratio: fraction of junction scenes in [0, 1]; None: 0.5 (1.0 for left-turn only).
        jobs: worker processes (>= 1).
        map_size: ``small`` or ``city``.
        overwrite: replace an existing non-empty output folder's generated files.
        first_scene_id: id of scene 0 (ids are consecutive decimal integers).
        progress: show a progress bar.
        twins: (hidden kinds only) write every scene twice, B not going then B going, under ids
            ``first + 2 i`` and ``first + 2 i + 1``: ``2 * num_scenes`` files.
    """

    out_dir: Path
    num_scenes: int
    seed: int = 0
    kind: KindChoice = KindChoice.MIXED
    junction_ratio: float | None = None
    jobs: int = 1
    map_size: MapSize = MapSize.SMALL
    overwrite: bool = False
    first_scene_id: int = 1
    progress: bool = False
    twins: bool = False

    def validate(self) -> None:
        """Raise ``ConfigError`` with a clear message on any bad value."""
        if not 1 <= self.num_scenes <= MAX_SCENES:
            raise ConfigError(f"--scenes must be between 1 and {MAX_SCENES}, got {self.num_scenes}")
        if self.twins and not self.kind.hidden:
            raise ConfigError(f"--twins needs a hidden-intention --kind (hidden-cut-in, ..., mixed-hidden), "
                              f"got --kind {self.kind.value}")
        if not 0 <= self.seed < 2**63:
            raise ConfigError(f"--seed must be a non-negative integer below 2**63, got {self.seed}")
        if self.jobs < 1:
            raise ConfigError(f"-j/--jobs must be at least 1, got {self.jobs}")
        if self.first_scene_id < 0:
            raise ConfigError(f"the first scene id must be non-negative, got {self.first_scene_id}")
        r = self.junction_ratio
        if r is not None:
            if not 0.0 <= r <= 1.0:
                raise ConfigError(f"--junction-ratio must be in [0, 1], got {r}")
            kinds = self.kind.kinds()
            if r < 1.0 and all(k in JUNCTION_ONLY for k in kinds):
                raise ConfigError(
                    f"--kind {self.kind.value} scenes happen only at junctions; use --junction-ratio 1 or omit it"
                )

    @property
    def effective_junction_ratio(self) -> float:
        if self.junction_ratio is not None:
            return self.junction_ratio
        return 1.0 if all(k in JUNCTION_ONLY for k in self.kind.kinds()) else DEFAULT_JUNCTION_RATIO


@dataclass
class SynthSummary:
    """What a run produced.

    Attributes:
        out_dir: the output folder. num_scenes: scenes written (twins count twice). failed: scene ids
        that could not be generated, with the reason. by_kind / junction / near_miss: counts.
        hidden / goes / probability_sum: hidden-intention scenes, those where B goes, and the sum of
        their stated probabilities. attempts: total simulation attempts (a design that misses its
        interaction or collides is redrawn).
        elapsed_s: wall time. map_segments: lane segments of the map. jobs: workers used.
    """

    out_dir: Path
    num_scenes: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    by_kind: dict[str, int] = field(default_factory=dict)
    junction: int = 0
    near_miss: int = 0
    goes: int = 0
    hidden: int = 0
    probability_sum: float = 0.0
    attempts: int = 0
    elapsed_s: float = 0.0
    map_segments: int = 0
    jobs: int = 1

    @property
    def scenes_per_s(self) -> float:
        return self.num_scenes / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def text(self) -> str:
        """A one-screen report."""
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.by_kind.items()))
        lines = [
            f"cgtp-synth: {self.num_scenes} scenes in {self.elapsed_s:.1f} s "
            f"({self.scenes_per_s:.0f} scenes/s with {self.jobs} job(s), "
            f"{self.scenes_per_s / max(self.jobs, 1):.0f} scenes/s/core)",
            f"  kinds: {kinds}",
            f"  junction: {self.junction}, non-junction: {self.num_scenes - self.junction}, "
            f"near-miss: {self.near_miss}",
            f"  simulation attempts: {self.attempts} ({self.attempts / max(self.num_scenes, 1):.2f} per scene)",
        ]
        if self.hidden:
            lines.append(f"  hidden intention: B goes in {self.goes} of {self.hidden} "
                         f"(stated probabilities sum to {self.probability_sum:.1f})")
        lines += [
            f"  map: {self.map_segments} lane segments",
            f"  failed: {len(self.failed)}",
        ]
        lines += [f"    {sid}: {why}" for sid, why in self.failed[:10]]
        lines.append(f"  output: {self.out_dir}")
        return "\n".join(lines)
