"""Layout of the two flat arrays of the compiled point location, one of floats and one of integers.

:func:`~clutch_ros.mpc.region_tree.locator_arrays` writes them and
:class:`~clutch_ros.mpc.kernel.TreeLocator` reads them; both take the indices
from here. Everything is in the physical parameter ``theta`` (``n`` entries).

The integer array starts with a header of :data:`HEADER` entries: the sizes
(:data:`N`, :data:`NU`, :data:`NSEQ`), the warm-start switch (:data:`WARM`),
and the offsets of the other parts, in the integer array (``I_``...) or in the
float array (``F_``...). After the header come

* the leaves: per leaf and per sequence, the number of the leaf's regions of
  that sequence, then their blocks (offsets into the float array);
* per region, its value piece (at :data:`I_RPIECE`);
* per sequence, the block of the region the previous call found, -1 if none
  (at :data:`LAST`);
* the neighbour lists: the blocks of the regions across each row of each region;
* per sequence, the first of its feasible-set halfspaces, and one entry past the
  last sequence's (at :data:`I_DOMAIN`).

The float array holds

* the tree, in depth-first order, a left child right after its parent: a node is
  ``[value, dim, right]`` (``theta[dim] <= value`` goes to the next record,
  else to record ``right``), a leaf ``[first, -1, end]`` (its entries
  ``first:end`` of the integer array);
* one block per region: ``[region, rows, lower (n), upper (n), rows x (a (n), b, first, end)]``,
  the bounding box and the halfspaces ``a.theta <= b``, each with the entries
  ``first:end`` of the integer array that list the regions across it;
* the value pieces ``P theta + Pb`` (at :data:`F_P`, :data:`F_PB`);
* the first-move laws ``u_0 = K theta + k`` (at :data:`F_LAW_GAIN`, :data:`F_LAW_OFFSET`);
* room for the first move the lookup returns (at :data:`F_U`);
* the feasible-set halfspaces ``[a (n), b]`` of all sequences (at :data:`F_DOMAIN`).
"""

from __future__ import annotations

__all__ = [
    "VERSION", "HEADER", "N", "NU", "NSEQ", "WARM", "LAST", "I_RPIECE", "I_DOMAIN",
    "F_P", "F_PB", "F_LAW_GAIN", "F_LAW_OFFSET", "F_U", "F_DOMAIN",
]

VERSION = 2
"""Version of the layout, part of the name of the arrays' files in the cache directory."""

N = 0
"""Header entry: the parameter dimension ``n``."""
NU = 1
"""Header entry: the number of inputs of the first move."""
NSEQ = 2
"""Header entry: the number of mode sequences."""
WARM = 3
"""Header entry: 1 if the lookup starts from the regions of the previous call."""
LAST = 4
"""Header entry: offset of the per-sequence regions of the previous call (integer array)."""
I_RPIECE = 5
"""Header entry: offset of the per-region value pieces (integer array)."""
I_DOMAIN = 6
"""Header entry: offset of the per-sequence first feasible-set halfspace (integer array)."""
F_P = 7
"""Header entry: offset of the value pieces' slopes, ``npieces x n`` (float array)."""
F_PB = 8
"""Header entry: offset of the value pieces' constants (float array)."""
F_LAW_GAIN = 9
"""Header entry: offset of the laws' gains ``K``, ``nregions x nu x n`` (float array)."""
F_LAW_OFFSET = 10
"""Header entry: offset of the laws' constants ``k``, ``nregions x nu`` (float array)."""
F_U = 11
"""Header entry: offset of the first move the lookup writes, ``nu`` entries (float array)."""
F_DOMAIN = 12
"""Header entry: offset of the feasible-set halfspaces, rows of ``n + 1`` (float array)."""
HEADER = 13
"""Entries of the header."""
