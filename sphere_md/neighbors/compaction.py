"""Compaction kernels of the list builds: rows of a boolean mask packed into bit words, prefix counts, and the
interleaved slot order that keeps neighbouring slots on different disks (sphere_md.neighbors)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _row_words(mask):
    """A boolean (N, M) mask as (N, W) uint32 words, W = ceil(M / 32): bit c % 32 of word c // 32 is column c."""
    n, m = mask.shape
    words = -(-m // 32)
    padded = jnp.pad(mask, ((0, 0), (0, 32 * words - m))).reshape(n, words, 32).astype(jnp.uint32)
    # distinct powers of two: their sum is their bitwise or
    return jnp.sum(padded << jnp.arange(32, dtype=jnp.uint32), axis=2, dtype=jnp.uint32)


def _ranks_in_row(mask):
    """Per element of a boolean (N, M) mask, the number of True entries before it in its row: an exclusive
    prefix count by population counts of the row's bit words (XLA's CPU cumsum over rows costs 6x more)."""
    n, m = mask.shape
    words = _row_words(mask)
    counts = jax.lax.population_count(words).astype(jnp.int32)
    blocks, before = [], jnp.zeros((n, 1), jnp.int32)
    for w in range(words.shape[1]):
        width = min(32, m - 32 * w)
        below = (jnp.uint32(1) << jnp.arange(width, dtype=jnp.uint32)) - jnp.uint32(1)     # the lower bits of each column
        blocks.append(before + jax.lax.population_count(words[:, w:w + 1] & below[None, :]).astype(jnp.int32))
        before = before + counts[:, w:w + 1]
    return jnp.concatenate(blocks, axis=1)


def _compact_rows(values, mask, width: int, fill):
    """Each row's ``values`` (N, M) where ``mask``, in column order, in the first slots of ``width``, the rest
    ``fill`` (entries beyond ``width`` are dropped: the caller compares the row counts with it).

    By the bit words of the mask: slot k of a row takes the column of the lowest set bit of its first nonzero
    word, which is then cleared (x & (x - 1)); the column of the lowest set bit of x is popcount((x & -x) - 1).
    A few elementwise passes over the (N, W) words per slot (a scan over the slots) and one gather, instead of a
    sort of every row (0.7 against 4.4 ms for N = 16 000 rows of 45 candidates, 9 slots).
    """
    n, m = mask.shape
    words = _row_words(mask)
    word_index = jnp.arange(words.shape[1], dtype=jnp.int32)
    one = jnp.uint32(1)

    def next_column(words, _):
        first = jnp.min(jnp.where(words != 0, word_index, words.shape[1]), axis=1)        # W: an empty row
        chosen = word_index[None, :] == first[:, None]
        x = jnp.sum(jnp.where(chosen, words, 0), axis=1, dtype=jnp.uint32)
        lowest = x & (~x + one)
        column = jnp.where(x != 0, 32 * first + jax.lax.population_count(lowest - one).astype(jnp.int32), m)
        return jnp.where(chosen, (x & (x - one))[:, None], words), column

    _, columns = jax.lax.scan(next_column, words, None, length=width)
    columns = columns.T
    picked = jnp.take_along_axis(values, jnp.minimum(columns, m - 1), axis=1)
    return jnp.where(columns < m, picked, fill)


def _exclusive_cumsum(x, block: int = 128):
    """Exclusive prefix sum of a 1-D int array, blocked (a cumsum within blocks of 128, then over the blocks):
    XLA's CPU cumsum over 16 000 entries takes 1.5x longer in one piece."""
    n = x.shape[0]
    blocks = -(-n // block)
    inner = jnp.cumsum(jnp.pad(x, (0, blocks * block - n)).reshape(blocks, block), axis=1)
    offsets = jnp.cumsum(inner[:, -1]) - inner[:, -1]
    return (inner + offsets[:, None]).reshape(-1)[:n] - x


def interleave_lanes(capacity: int) -> int:
    """The number of lanes of :func:`interleaved_slot` for ``capacity`` slots: its largest divisor <= 64."""
    return max(a for a in range(1, min(64, max(capacity, 1)) + 1) if capacity % a == 0)


def interleaved_slot(rank, capacity: int):
    """The slot of the pair of row-order rank ``rank`` (0 <= rank < capacity) in an interleaved table.

    With A = :func:`interleave_lanes` lanes and B = capacity / A, rank x B + y goes to slot y A + x: neighbouring
    slots hold pairs B apart in row order, so of different disks.  In row order the scatter-add of the pair
    forces onto their first disks updates the same row several times in a row, and each update waits for the
    last one's store: at N = 16 000 that scatter took 160 us against 45 us interleaved (XLA's CPU backend; the
    scatter onto the second disks, in no particular order, 55 us).
    """
    lanes = interleave_lanes(capacity)
    per_lane = jnp.asarray(capacity // lanes, rank.dtype)
    # C-style remainder and quotient (rank >= 0): jnp's % and // add sign corrections
    return jax.lax.rem(rank, per_lane) * lanes + jax.lax.div(rank, per_lane)


def interleaved_rank(slot, capacity: int):
    """The inverse of :func:`interleaved_slot`: the row-order rank held by ``slot`` of an interleaved table
    (slot y A + x holds rank x B + y, A lanes of B slots)."""
    lanes = interleave_lanes(capacity)
    lanes_arr = jnp.asarray(lanes, slot.dtype)
    return jax.lax.rem(slot, lanes_arr) * jnp.asarray(capacity // lanes, slot.dtype) + jax.lax.div(slot, lanes_arr)
