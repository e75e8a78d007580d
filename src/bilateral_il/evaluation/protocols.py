"""The dev and test protocols (DESIGN.md §9, docs/evaluation.md): heights and run seeds.

Every choice is made on the dev protocol; the tables are measured on the test protocol,
with seeds no choice looked at. Seed ``k`` of a protocol is ``first seed + k``.
"""

from __future__ import annotations

from dataclasses import dataclass

from bilateral_il.task import TEST_HEIGHTS_MM

#: Dev paper heights: between the training heights (70, 45, 19), none a Table II height.
DEV_HEIGHTS_MM = (62.0, 38.0, 25.0)
DEV_SEED0 = 5000
TEST_SEED0 = 7000
SUDDEN_SEED0 = 8000
#: Most run seeds per height of a protocol: the dev report's seeds (5000-5499) then stay
#: apart from checkpoint selection's (5500-5999, ``experiments.selection``) and the test
#: protocol's (7000-7499) from the sudden-drop runs' (8000+); tested.
MAX_PROTOCOL_SEEDS = 500


@dataclass(frozen=True)
class Protocol:
    """A set of paper heights and the first run seed of a protocol."""

    name: str
    heights_mm: tuple[float, ...]
    seed0: int
    surfaces: tuple[str | None, ...] = (None,)
    """Surfaces under the pen (None: the paper on the desk); the conditions are heights × surfaces."""

    def conditions(self) -> list:
        """A :class:`~bilateral_il.task.HeightSchedule` per height × surface."""
        from bilateral_il.task import HeightSchedule

        return [HeightSchedule.constant(h, sf) for h in self.heights_mm for sf in self.surfaces]

    def seeds(self, n: int) -> list[int]:
        """The protocol's first ``n`` run seeds (UserError beyond :data:`MAX_PROTOCOL_SEEDS`)."""
        from bilateral_il.errors import require

        require(
            isinstance(n, int) and 0 <= n <= MAX_PROTOCOL_SEEDS,
            f"--seeds must be between 1 and {MAX_PROTOCOL_SEEDS} per height (the {self.name} protocol's "
            f"seeds stay apart from the other protocols'), got {n!r}",
        )
        return [self.seed0 + k for k in range(n)]


PROTOCOLS = {
    "dev": Protocol("dev", DEV_HEIGHTS_MM, DEV_SEED0),
    "test": Protocol("test", TEST_HEIGHTS_MM, TEST_SEED0),
}
