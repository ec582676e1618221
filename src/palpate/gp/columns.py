"""Lazy grid columns: the exact GP's grid rows brought up to date per column, on demand.

The exact GP keeps ``V = L^-1 K(X, grid)`` (n, N). A told block of points appends rows
to the factor ``L`` and to the stored kernel rows ``K(X, grid)``; the rows of ``V`` for
those points are computed only for the columns (grid points) that something asks for:
the acquisition's best candidates, a fantasy's subset, or the whole grid's variance.

Each column keeps how many rows of ``V`` are valid (always the end of a told block), and
its variance sum ``s0 = 1 - sum(V[:valid]^2)`` over those rows. Conditioning only shrinks
the variance, so a stale column's ``s0`` bounds its current one from above, which is what
an acquisition's pruning needs. :func:`catch_up` brings a set of columns up to date by
replaying the blocks they missed in order, with the same BLAS calls as the eager update
of the whole grid (a ``dgemm`` subtracting ``L12^T V[:n0]``, a ``dtrsm`` with ``L22``, and
the block's squared rows taken off ``s0``), grouped by valid count, so the rows equal
the eager ones.
"""

from __future__ import annotations

import bisect

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas

__all__ = ["catch_up", "CHUNK_COLUMNS"]

F64 = NDArray[np.float64]

#: Columns gathered at a time when a group is brought up to date (bounds the temporaries).
CHUNK_COLUMNS = 8192


def catch_up(
    V: F64,
    K: F64,
    L: F64,
    s0: F64,
    valid: NDArray[np.intp],
    starts: list[int],
    n: int,
    cols: NDArray[np.intp] | None = None,
) -> int:
    """Bring columns ``cols`` (all when None) of ``V`` up to the first ``n`` rows; returns
    how many columns were stale.

    ``V`` (cap, N) grid rows, ``K`` (cap, N) kernel rows ``K(X, grid)``, ``L`` (cap, cap)
    the Cholesky factor, ``s0`` (N,) the variance sums, ``valid`` (N,) each column's count
    of valid rows, ``starts`` the first row of every told block in order (a column's
    valid count is always one of them, or ``n``). ``cols`` must not repeat an index.
    """
    N = len(valid)
    if cols is None:
        stale = np.flatnonzero(valid < n)
    else:
        stale = cols[valid[cols] < n]
    if not len(stale):
        return 0
    counts = valid[stale]
    lo = int(counts.min())
    if 2 * len(stale) >= N:
        # most of the grid: every column on V's own memory from the oldest count (a column
        # further along gets its rows recomputed by the same operations, its sums untouched)
        _replay_all(V, K, L, s0, starts, lo, n, None if len(stale) == N and int(counts.max()) == lo else valid)
    else:
        order = np.argsort(counts, kind="stable")
        stale, counts = stale[order], counts[order]
        for c0 in range(0, len(stale), CHUNK_COLUMNS):
            _replay(V, K, L, s0, starts, n, stale[c0 : c0 + CHUNK_COLUMNS], counts[c0 : c0 + CHUNK_COLUMNS])
    valid[stale] = n
    return len(stale)


def _blocks(starts: list[int], k: int, n: int) -> list[tuple[int, int]]:
    """The told blocks ``(n0, n1)`` from row ``k`` to row ``n``."""
    i = bisect.bisect_left(starts, k)
    if i == len(starts) or starts[i] != k:
        raise AssertionError(f"valid count {k} is not the start of a told block {starts}")
    ends = starts[i + 1 :] + [n]
    return [(a, b) for a, b in zip(starts[i:], ends, strict=True) if a < n]


def _replay_all(V: F64, K: F64, L: F64, s0: F64, starts: list[int], k: int, n: int,
                valid: NDArray[np.intp] | None = None) -> None:
    """Every column from ``k`` valid rows to ``n``, on ``V``'s own memory (column-major:
    ``V.T`` (N, cap) row-major), one ``dgemm`` and one ``dtrsm`` per block; with ``valid``
    (N,), a block's squares are taken off ``s0`` only for the columns that missed it."""
    Vt = V.T
    for n0, n1 in _blocks(starts, k, n):
        B = np.array(K[n0:n1].T, order="F")  # (N, m), a copy
        if n0:
            B -= Vt[:, :n0] @ L[n0:n1, :n0].T
        B = blas.dtrsm(1.0, np.asfortranarray(L[n0:n1, n0:n1]), B, side=1, lower=1, trans_a=1, overwrite_b=1)
        Vt[:, n0:n1] = B
        sq = np.einsum("ij,ij->i", B, B)
        if valid is not None:
            sq[valid > n0] = 0.0
        s0 -= sq
        np.maximum(s0, 0.0, out=s0)


def _replay(V: F64, K: F64, L: F64, s0: F64, starts: list[int], n: int, g: NDArray[np.intp],
            counts: NDArray[np.intp]) -> None:
    """Columns ``g`` (c,) with ``counts`` (c,, increasing) valid rows, to ``n``: their rows
    gathered (contiguous per column), updated block by block (each block on the columns
    that miss it, a leading run of ``g``), written back."""
    Vt = V.T  # (N, cap) row-major: row j holds grid column j
    lo = int(counts[0])
    W = np.take(Vt, g, axis=0)  # whole rows (c, cap): entries past a column's count are rewritten below
    s = s0[g]
    for n0, n1 in _blocks(starts, lo, n):
        p = int(np.searchsorted(counts, n0, side="right"))  # the columns holding at most n0 rows
        B = np.asfortranarray(K[n0:n1].take(g[:p], axis=1).T)  # (p, m)
        if n0:
            B -= W[:p, :n0] @ L[n0:n1, :n0].T
        B = blas.dtrsm(1.0, np.asfortranarray(L[n0:n1, n0:n1]), B, side=1, lower=1, trans_a=1, overwrite_b=1)
        W[:p, n0:n1] = B
        sp = s[:p]
        sp -= np.einsum("ij,ij->i", B, B)
        np.maximum(sp, 0.0, out=sp)
    Vt[g] = W  # the rows a column held already come back unchanged
    s0[g] = s
