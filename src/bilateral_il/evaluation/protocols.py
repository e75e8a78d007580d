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


@dataclass(frozen=True)
class Protocol:
    """A set of paper heights and the first run seed of a protocol."""

    name: str
    heights_mm: tuple[float, ...]
    seed0: int

    def seeds(self, n: int) -> list[int]:
        """The protocol's first ``n`` run seeds."""
        return [self.seed0 + k for k in range(n)]


PROTOCOLS = {
    "dev": Protocol("dev", DEV_HEIGHTS_MM, DEV_SEED0),
    "test": Protocol("test", TEST_HEIGHTS_MM, TEST_SEED0),
}
