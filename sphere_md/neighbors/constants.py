"""The neighbor list's constants: the cells' safety factor, the skin fractions, slot alignment, contact margins."""

from __future__ import annotations

# Cells are made this much wider than the cutoff, so that round-off in the cell index (float32 theta, phi)
# can never separate a pair closer than the cutoff by two cells.
_CELL_SAFETY = 1.0 + 1e-3


# The list's default Verlet skin [d]: rebuilds every ~skin / (4 v dt) steps against (1 + skin)^2 more pairs.  0.5
# with the contact skin 1/4 of it ran at 0.80-0.88 of the step time of 0.3 with 1/12 for N = 4 000 to 64 000,
# falling or settled, and the same at N = 100 (benchmarks/skin_lockstep.json, docs/results/performance.md).
DEFAULT_SKIN = 0.5


# The list is complete while every disk is within this fraction of the skin of its reference position ...
VALID_FRACTION = 0.5


# ... and update() rebuilds it at a force evaluation where some disk has moved more than this fraction: 1 % of
# it kept in hand for the positions after the step (Gear's corrector; module docstring).
REBUILD_FRACTION = VALID_FRACTION * (1.0 - 1e-2)


# The contact list's skin, as a fraction of the list's skin, and the distance from the list's build beyond which
# a contact build rebuilds the whole list first, (1 - CONTACT_FRACTION) / 2 = 3/8 of the skin: then every pair
# the contact list looks for is in the list (module docstring).  1/4 of the default skin (0.125 d) keeps the
# contact capacity at its planar bound 3 N (sphere_md.capacities: s < 0.13 d), so the wider contact skin costs no
# law slots and a falling disk remakes the contact list 5x less often (docs/results/performance.md, "Tuning").
CONTACT_FRACTION = 1 / 4


CONTACT_BUILD_FRACTION = 0.5 * (1.0 - CONTACT_FRACTION)


# Measured capacities (pair and contact slots) are rounded up to a multiple of this: XLA's CPU loops over an odd
# number of slots run 1.5x slower (docs/results/performance.md, "Tuning").
SLOT_ALIGNMENT = 64


# The contact list's capacity: the count found times this plus this fraction of N (module docstring of allocate).
# Every slot costs the law's full price, so the margin is kept small (docs/results/performance.md, "Tuning"); a
# count that grows past it is an overflow, redone with 1.25^2 times the count seen (reallocate).
CONTACT_MULTIPLIER = 1.1


CONTACT_MARGIN = 1 / 32
