"""The independent blocks of a QP structure (``shields.solve.batch_qp`` solves them one by one).

A block is a set of variables and the rows that hold them, no row touching two blocks (in
decentralized mode: one agent's inputs, CLF slack, gains and elastic variables, and its own
rows). Found from the structure's pattern by union-find over the rows, once per structure;
each block's variables are marked shared (in several rows) or private to one row, which the
solver eliminates row by row.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numba import njit


@dataclass(frozen=True)
class Blocks:
    """The blocks of one QP structure: variables and rows ordered by block (``*_ptr`` the
    start of each block in ``var_index`` / ``row_index``), and per ordered row its non-zeros
    (``nz_ptr``): their index in the structure's pattern and their column within the block."""

    var_ptr: np.ndarray
    var_index: np.ndarray
    row_ptr: np.ndarray
    row_index: np.ndarray
    nz_ptr: np.ndarray
    nz_index: np.ndarray
    nz_col: np.ndarray
    shared: np.ndarray  # per ordered variable: its index among its block's shared ones, or -1
    private_row: np.ndarray  # per ordered variable in exactly one row: that row in its block

    @property
    def n_blocks(self) -> int:
        return len(self.var_ptr) - 1

    @cached_property
    def row_block(self) -> np.ndarray:
        """The block of each row of the structure."""
        out = np.empty(len(self.row_index), dtype=np.int64)
        out[self.row_index] = np.repeat(np.arange(self.n_blocks), np.diff(self.row_ptr))
        return out

    @property
    def sizes(self) -> tuple[np.ndarray, np.ndarray]:
        """Variables and rows per block."""
        return np.diff(self.var_ptr), np.diff(self.row_ptr)


@lru_cache(maxsize=8)
def blocks_of(structure) -> Blocks:
    """The independent blocks of a ``shields.solve.qp.QPStructure`` (cached per structure)."""
    rows, cols = structure.pattern
    return Blocks(*_blocks(structure.n_vars, structure.n_rows, rows.astype(np.int64),
                           cols.astype(np.int64)))


@njit(cache=True)
def _bucket(label, count):
    """Counting sort of items by block ``label`` (``count`` blocks): block starts ``ptr``
    (count+1,), the items in block order ``index`` and each item's place ``slot`` in it."""
    n = label.shape[0]
    ptr = np.zeros(count + 1, dtype=np.int64)
    for i in range(n):
        ptr[label[i] + 1] += 1
    ptr = np.cumsum(ptr)
    index, slot = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    fill = ptr[:-1].copy()
    for i in range(n):
        b = label[i]
        index[fill[b]] = i
        slot[i] = fill[b]
        fill[b] += 1
    return ptr, index, slot


@njit(cache=True)
def _find(parent, v):
    while parent[v] != v:
        parent[v] = parent[parent[v]]
        v = parent[v]
    return v


@njit(cache=True)
def _blocks(n_vars, n_rows, rows, cols):
    """Union-find over the rows' columns, then a counting sort of variables, rows and
    non-zeros by block (blocks numbered by their first variable)."""
    parent = np.arange(n_vars)
    first = np.full(n_rows, -1)
    for m in range(rows.shape[0]):
        r, c = rows[m], cols[m]
        if first[r] < 0:
            first[r] = c
        else:
            a, b = _find(parent, first[r]), _find(parent, c)
            if a != b:
                parent[max(a, b)] = min(a, b)
    label = np.full(n_vars, -1)
    block_of_root = np.full(n_vars, -1)
    count = 0
    for v in range(n_vars):
        root = _find(parent, v)
        if block_of_root[root] < 0:
            block_of_root[root] = count
            count += 1
        label[v] = block_of_root[root]
    row_label = np.zeros(n_rows, dtype=np.int64)  # a row without non-zeros joins block 0
    for r in range(n_rows):
        if first[r] >= 0:
            row_label[r] = label[first[r]]
    var_ptr, var_index, var_slot = _bucket(label, count)
    row_ptr, row_index, position = _bucket(row_label, count)
    local = var_slot - var_ptr[label]  # a variable's place inside its block
    nz_ptr = np.zeros(n_rows + 1, dtype=np.int64)
    for m in range(rows.shape[0]):
        nz_ptr[position[rows[m]] + 1] += 1
    nz_ptr = np.cumsum(nz_ptr)
    nz_index = np.empty(rows.shape[0], dtype=np.int64)
    nz_col = np.empty(rows.shape[0], dtype=np.int64)
    fill = nz_ptr[:-1].copy()
    for m in range(rows.shape[0]):
        at = fill[position[rows[m]]]
        nz_index[at] = m
        nz_col[at] = local[cols[m]]
        fill[position[rows[m]]] += 1
    # a variable in exactly one row is private to it (eliminated row by row in _direction)
    uses = np.zeros(n_vars, dtype=np.int64)
    for m in range(rows.shape[0]):
        uses[cols[m]] += 1
    shared = np.full(n_vars, -1, dtype=np.int64)
    private_row = np.full(n_vars, -1, dtype=np.int64)
    for b in range(count):
        k = 0
        for at in range(var_ptr[b], var_ptr[b + 1]):
            if uses[var_index[at]] > 1:
                shared[at] = k
                k += 1
    for r in range(n_rows):
        b = row_label[r]
        for at in range(nz_ptr[position[r]], nz_ptr[position[r] + 1]):
            v = var_ptr[b] + nz_col[at]
            if uses[var_index[v]] == 1:
                private_row[v] = position[r] - row_ptr[b]
    return (var_ptr, var_index, row_ptr, row_index, nz_ptr, nz_index, nz_col, shared,
            private_row)
