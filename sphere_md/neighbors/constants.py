"""The neighbor list's constants: the cells' safety factor, the skin fractions, slot alignment, contact margins."""

from __future__ import annotations

# Cells are made this much wider than the cutoff, so that round-off in the cell index (float32 theta, phi)
# can never separate a pair closer than the cutoff by two cells.
_CELL_SAFETY = 1.0 + 1e-3


# The list is complete while every disk is within this fraction of the skin of its reference position ...
VALID_FRACTION = 0.5


# ... and update() rebuilds it at a force evaluation where some disk has moved more than this fraction: 1 % of
# it kept in hand for the positions after the step (Gear's corrector; module docstring).
REBUILD_FRACTION = VALID_FRACTION * (1.0 - 1e-2)


# The contact list's skin, as a fraction of the list's skin, and the distance from the list's build beyond which
# a contact build rebuilds the whole list first, (1 - CONTACT_FRACTION) / 2 = 11/24 of the skin: then every pair
# the contact list looks for is in the list (module docstring).  At N = 16 000 in the benchmark (in-process A/B of
# its chunks): 1/4 -> 1/8 -> 1/12 of the skin took 22 656 -> 18 176 -> 15 808 law slots, 145 -> 283 -> ~400
# contact builds (~0.7 ms each) per 2480 steps, and each step 3-5 % and then 1-4 % less; 1/16 was slower.
CONTACT_FRACTION = 1 / 12


CONTACT_BUILD_FRACTION = 0.5 * (1.0 - CONTACT_FRACTION)


# Measured capacities (pair and contact slots) are rounded up to a multiple of this: XLA's CPU loops over an odd
# number of slots ran 1.5x slower (2.21 against 1.43 ms a step at N = 16 000 with 25 623 against 25 624 slots).
SLOT_ALIGNMENT = 64


# The contact list's capacity: the count found times this plus this fraction of N (module docstring of allocate).
# Every slot costs the law's full price, so the margin is kept small: 26 176 -> 22 400 slots (count 20 175) made
# the run loop 0.15 ms a step faster at N = 16 000; a count that grows past it is an overflow, redone with 1.25^2
# times the count seen (reallocate).
CONTACT_MULTIPLIER = 1.1


CONTACT_MARGIN = 1 / 32
