"""Compiled point location for the infinity-norm partition: a tree of boxes whose leaves list candidate regions.

:class:`~clutch_ros.mpc.locate.ValueLocator` (the numpy reference) evaluates
every value piece of the admissible sequences at each call (3644 pieces at
N = 2) to find the region that holds the point. :class:`TreeLocator` gives the
same answer from a few halfspace tests:

* Offline (when it is made), a tree of boxes that halve the parameter box, one
  coordinate at a time (:func:`~clutch_ros.mpc.region_tree.build_region_tree`). A box keeps a region unless
  one of three cheap tests proves that the region holds none of its points:
  the region's bounding box misses the box, one of the region's rows is
  violated at every corner, or the region's value piece is below another
  piece of its sequence everywhere in the box (the sequence's LP value is the
  largest of its pieces, so that region cannot be where the value is). A box
  is split, along the coordinate that leaves the fewest regions in its fuller
  half, while a sequence keeps more than ``leaf_regions`` regions in it.
* For each region and each of its rows, the regions of its sequence across that
  row (they carry the same hyperplane, reversed), for a walk between neighbours.
* With the MPC problem at hand, per sequence, a few halfspaces that hold on its
  whole feasible set, each proven by one LP over decision and parameter: a
  point outside one of them lies in no region of that sequence.
* Online, with the warm start, each sequence walks from the region it returned
  on the previous call, across the rows the point violates, to the neighbour
  that holds it (consecutive samples of a launch mostly stay in their region or
  step to a neighbour). Sequences not found that way go down the tree to the
  point's leaf, whose regions are tested in turn (bounding box, then rows),
  skipping a sequence whose feasible-set halfspaces the point violates. A leaf
  lists its regions sequence by sequence, each list led by its length, so a
  sequence already found or skipped costs one read, however many regions the
  leaf holds. The
  cheapest region found wins, ties to the lower sequence index, and its law
  gives the first move.

Every region that can hold the point is in its leaf, so the answer is that of
the full search. The lookup is one machine-code function (numba, cached on
disk after the first compilation) over two flat arrays, one of floats and one
of integers, laid out for few cache misses: the tree in depth-first order (a
left child follows its parent), and each region's bounding box, rows and
neighbour lists in one block (:mod:`~clutch_ros.mpc.layout`). Everything is in the physical parameter
``theta``. Building the arrays takes seconds, so they are kept per process and
in a cache directory (:func:`~clutch_ros.mpc.region_tree.cache_dir`) under a hash of the
partition; :mod:`~clutch_ros.mpc.region_tree` builds them.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from clutch_ros.mpc import layout
from clutch_ros.mpc.locate import Location, ValueLocator
from clutch_ros.mpc.online import TIE_TOLERANCE
from clutch_ros.mpc.partition import Partition
from clutch_ros.mpc.problem import MpcProblem
from clutch_ros.mpc.region_tree import locator_arrays

__all__ = ["TreeLocator", "INSIDE_TOL", "LOOKUP_SIGNATURE", "load_lookup"]

INSIDE_TOL = 1e-9
"""Halfspace slack under which a point counts as inside a region (as in :mod:`~clutch_ros.mpc.locate`)."""

_WALK = 6
"""Steps of the warm start's walk from the previous region before the tree takes over."""


def _lookup(theta: NDArray[np.float64], F: NDArray[np.float64], I: NDArray[np.int64]) -> tuple[int, float]:
    """Region (-1 if none) and cost at the physical parameter ``theta``; the first move goes to ``F[I[layout.F_U]:]``.

    ``I[layout.LAST + s]`` receives the block of the region of sequence ``s`` that contains ``theta``
    (-1 if none). With the warm start (``I[layout.WARM]``), the region it held from the previous call is
    tested first, and the leaf's regions of that sequence are skipped if it still contains
    ``theta`` (a sequence's regions do not overlap).
    """
    n, nu, nseq, last = I[layout.N], I[layout.NU], I[layout.NSEQ], I[layout.LAST]
    found = 0
    for s in range(nseq):
        block = I[last + s]
        block = _walk(theta, F, I, block, n) if I[layout.WARM] and block >= 0 else -1
        I[last + s] = block
        found += block >= 0
    if found < nseq:
        e = 0
        while F[3 * e + 1] >= 0.0:
            e = e + 1 if theta[int(F[3 * e + 1])] <= F[3 * e] else int(F[3 * e + 2])
        # The leaf: per sequence, the number of its regions, then their blocks.
        q = int(F[3 * e])
        for s in range(nseq):
            count = I[q]
            q += 1
            if count > 0 and I[last + s] < 0 and not _outside_domain(theta, F, I, s, n):
                for t in range(q, q + count):
                    if _inside(theta, F, I[t], n):
                        I[last + s] = I[t]
                        break
            q += count
    P, Pb, rpiece = I[layout.F_P], I[layout.F_PB], I[layout.I_RPIECE]
    best_region, best_cost = -1, np.inf
    for s in range(nseq):
        block = I[last + s]
        if block >= 0:
            r = int(F[block])
            cost = _piece_value(theta, F, P, Pb, I[rpiece + r], n)
            if cost < best_cost - TIE_TOLERANCE * (1.0 + abs(cost)):
                best_region, best_cost = r, cost
    if best_region >= 0:
        oK = I[layout.F_LAW_GAIN] + best_region * nu * n
        ok = I[layout.F_LAW_OFFSET] + best_region * nu
        for i in range(nu):
            acc = F[ok + i]
            for j in range(n):
                acc += F[oK + i * n + j] * theta[j]
            F[I[layout.F_U] + i] = acc
    return best_region, best_cost


def _piece_value(theta, F, P, Pb, k, n):  # type: ignore[no-untyped-def]
    """Value of piece ``k`` at ``theta``."""
    v = F[Pb + k]
    row = P + k * n
    for j in range(n):
        v += F[row + j] * theta[j]
    return v


def _excess(theta, F, row, n):  # type: ignore[no-untyped-def]
    """``a.theta - b`` for the row ``[a (n), b]`` stored at ``row``."""
    excess = -F[row + n]
    for j in range(n):
        excess += F[row + j] * theta[j]
    return excess


def _inside(theta, F, block, n):  # type: ignore[no-untyped-def]
    """Whether the region stored at ``block`` contains ``theta``: its bounding box, then its halfspaces.

    A block is ``[region, rows, lower (n), upper (n), rows x (a (n), b, first, end)]``, where
    ``first:end`` are the entries of the integer array that list the regions across that row.
    """
    if not _in_bounding_box(theta, F, block, n):
        return False
    row = block + 2 + 2 * n
    for _ in range(int(F[block + 1])):
        if _excess(theta, F, row, n) > INSIDE_TOL:
            return False
        row += n + 3
    return True


def _outside_domain(theta, F, I, s, n):  # type: ignore[no-untyped-def]
    """Whether ``theta`` violates one of the halfspaces proven to hold on the feasible set of sequence ``s``."""
    row = I[layout.F_DOMAIN] + I[I[layout.I_DOMAIN] + s] * (n + 1)
    for _ in range(I[I[layout.I_DOMAIN] + s], I[I[layout.I_DOMAIN] + s + 1]):
        if _excess(theta, F, row, n) > INSIDE_TOL:
            return True
        row += n + 1
    return False


def _in_bounding_box(theta, F, block, n):  # type: ignore[no-untyped-def]
    lower = block + 2
    upper = lower + n
    for j in range(n):
        x = theta[j]
        if x < F[lower + j] or x > F[upper + j]:
            return False
    return True


def _worst_row(theta, F, block, n):  # type: ignore[no-untyped-def]
    """The largest excess of ``theta`` over the halfspaces of the region at ``block``."""
    worst = -np.inf
    row = block + 2 + 2 * n
    for _ in range(int(F[block + 1])):
        worst = max(worst, _excess(theta, F, row, n))
        row += n + 3
    return worst


def _walk(theta, F, I, block, n):  # type: ignore[no-untyped-def]
    """The region that contains ``theta``, found by walking from the region at ``block``; -1 if not found.

    From the current region, across each halfspace that ``theta`` violates, to the neighbour there
    that contains ``theta``; failing that, on to the neighbour across those halfspaces that it
    violates least, for at most ``_WALK`` steps.
    """
    for _ in range(_WALK):
        step, least = -1, np.inf
        row = block + 2 + 2 * n
        violated = False
        for _ in range(int(F[block + 1])):
            if _excess(theta, F, row, n) > INSIDE_TOL:
                violated = True
                for q in range(int(F[row + n + 1]), int(F[row + n + 2])):
                    other = I[q]
                    if other != step and other != block:
                        worst = _worst_row(theta, F, other, n)
                        if worst <= INSIDE_TOL and _in_bounding_box(theta, F, other, n):
                            return other
                        if worst < least:
                            step, least = other, worst
            row += n + 3
        if not violated:
            return block
        if step < 0:
            return -1
        block = step
    return -1


_piece_value = numba.njit(cache=True, inline="always")(_piece_value)
_excess = numba.njit(cache=True, inline="always")(_excess)
_inside = numba.njit(cache=True)(_inside)
_worst_row = numba.njit(cache=True)(_worst_row)
_outside_domain = numba.njit(cache=True)(_outside_domain)
_in_bounding_box = numba.njit(cache=True, inline="always")(_in_bounding_box)
_walk = numba.njit(cache=True)(_walk)
lookup = numba.njit(cache=True)(_lookup)

LOOKUP_SIGNATURE = (numba.types.float64[::1], numba.types.float64[::1], numba.types.int64[::1])
"""The one signature :func:`lookup` is called with: ``theta``, the float array and the integer array, contiguous."""


def load_lookup() -> bool:
    """Make :func:`lookup`'s machine code ready in this process (from numba's disk cache, else compiled).

    The first call of a numba function in a process also sets up numba's
    compiler (its imports and typing registries): seconds that hold the
    interpreter lock. A process that answers states in one thread while
    another makes a :class:`TreeLocator` calls this before it answers any.
    Returns whether the code came from the disk cache.
    """
    hits = sum(lookup.stats.cache_hits.values())
    lookup.compile(LOOKUP_SIGNATURE)
    return sum(lookup.stats.cache_hits.values()) > hits


class TreeLocator:
    """The point location of :class:`~clutch_ros.mpc.locate.ValueLocator` on a tree of boxes, compiled.

    Same interface: ``theta`` is the physical parameter and must lie in the box
    (:meth:`in_box`). See the module doc for the method; ``leaf_regions`` and
    ``max_depth`` are those of :func:`~clutch_ros.mpc.region_tree.build_region_tree`.
    """

    def __init__(self, partition: Partition, *, warm_start: bool = True, problem: MpcProblem | None = None,
                 leaf_regions: int = 1, max_depth: int = 16) -> None:
        self.partition = p = partition
        self._lo, self._hi = p.center - p.halfwidth, p.center + p.halfwidth
        floats, ints, stats = locator_arrays(p, problem, leaf_regions, max_depth)
        self._floats, self._ints = floats.copy(), ints.copy()
        self.nodes, self.leaves = int(stats["nodes"]), int(stats["leaves"])
        self.leaf_regions, self.domain_rows = stats["leaf_regions"], stats["domain_rows"]
        self.npieces = int(stats["pieces"])
        self._u = self._floats[self._ints[layout.F_U]:self._ints[layout.F_U] + self._ints[layout.NU]]
        self._ints[layout.WARM] = warm_start
        lookup(np.ascontiguousarray(p.center, dtype=np.float64), self._floats, self._ints)
        # (that first call compiled the lookup, or loaded it from numba's cache)
        self.reset()

    @property
    def warm_start(self) -> bool:
        return bool(self._ints[layout.WARM])

    @warm_start.setter
    def warm_start(self, on: bool) -> None:
        self._ints[layout.WARM] = bool(on)

    def reset(self) -> None:
        """Forget the regions of the previous call (the warm start)."""
        last = self._ints[layout.LAST]
        self._ints[last:last + self._ints[layout.NSEQ]] = -1

    def __getstate__(self) -> dict[str, object]:
        state = dict(self.__dict__)
        del state["_u"]  # a view of ``_floats``, where the lookup writes the move; pickle would copy it
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._u = self._floats[self._ints[layout.F_U]:self._ints[layout.F_U] + self._ints[layout.NU]]

    in_box = ValueLocator.in_box

    def locate(self, theta: NDArray[np.float64]) -> Location:
        """Region of least cost containing ``theta`` (region -1 if none), and its cost."""
        return _location(Location, lookup(theta, self._floats, self._ints))

    def first_move(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, Location]:
        """First move ``u_0`` (Nm) at ``theta``, and where it was found."""
        found = lookup(theta, self._floats, self._ints)
        return (self._u.copy() if found[0] >= 0 else None), _location(Location, found)


_location = tuple.__new__
"""``Location`` from the lookup's ``(region, cost)`` without the keyword handling of its constructor."""

