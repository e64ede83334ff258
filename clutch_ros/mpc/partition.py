"""The explicit MPC partition and its versioned file.

A partition holds, for every critical region of every mode sequence, the
halfspaces ``A th <= b`` of the region in the normalised parameter
``th = (theta - center) / halfwidth``, the affine first-move law
``u_0 = K th + k``, the sequence cost ``1/2 th' C th + c th + c0`` (affine for the
infinity norm, ``C = 0``), the bounding box and the mode sequence.

The file is a NumPy ``.npz`` archive with a JSON header. The header carries the
SHA-256 ``digest`` of the design model, the configuration and
:data:`SOLVER_VERSION`, plus a SHA-256 of the array contents. :func:`load_partition`
refuses a file that is not a partition, is truncated or corrupt
(:class:`PartitionFormatError`), or whose digest differs from the one expected
for the controller's plant and configuration (:class:`PartitionMismatchError`,
which names what differs).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FORMAT_VERSION", "SOLVER_VERSION", "Partition", "SearchTree", "PartitionError", "PartitionFormatError",
    "PartitionMismatchError", "box_rows", "load_partition", "save_partition",
]

FORMAT_VERSION = 1
"""Layout of the partition file."""

SOLVER_VERSION = "empc-1"
"""Version of the problem construction and the multiparametric solver; part of the digest."""

_ARRAYS = ("center", "halfwidth", "offsets", "A", "b", "law", "cost_linear", "cost_constant",
           "sequence", "lower", "upper", "modes")
_TREE = ("planes_A", "planes_b", "plane", "left", "right", "leaf_offsets", "leaf_regions")


class PartitionError(Exception):
    """A partition file cannot be used."""


class PartitionFormatError(PartitionError):
    """The file is missing, not a partition, truncated or corrupt."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"explicit MPC partition {path!r} is unusable: {reason}")
        self.path = path
        self.reason = reason


class PartitionMismatchError(PartitionError):
    """The partition was built for another model, configuration or solver version."""

    def __init__(self, path: str, expected: str, found: str, differences: list[str]) -> None:
        detail = "; ".join(differences) if differences else "the design model matrices differ"
        super().__init__(f"explicit MPC partition {path!r} does not match this controller "
                         f"(digest {found[:12]} in the file, {expected[:12]} expected): {detail}. "
                         f"Rebuild it with 'clutch_ros build-empc'.")
        self.path = path
        self.expected = expected
        self.found = found
        self.differences = differences


@dataclasses.dataclass(frozen=True)
class SearchTree:
    """Arrays of the search tree over the regions, kept in the partition file for the quadratic cost.

    Node ``n`` tests hyperplane ``plane[n]``: ``planes_A[h] th <= planes_b[h]``
    goes to ``left[n]``, else ``right[n]``; a child ``c < 0`` is leaf ``-c - 1``,
    whose regions are ``leaf_regions[leaf_offsets[l]:leaf_offsets[l + 1]]``
    (built by :func:`~clutch_ros.mpc.locate.build_search_tree`).
    """

    planes_A: NDArray[np.float64]
    planes_b: NDArray[np.float64]
    plane: NDArray[np.int32]
    left: NDArray[np.int32]
    right: NDArray[np.int32]
    leaf_offsets: NDArray[np.int64]
    leaf_regions: NDArray[np.int32]


def box_rows(A: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which rows of ``A th <= b`` are faces of the normalised parameter box (``+/- th_j <= 1``)."""
    big = np.abs(A) > 1e-12
    return (big.sum(axis=1) == 1) & (np.abs(np.abs(A).max(axis=1) - 1.0) < 1e-12) & (np.abs(b - 1.0) < 1e-12)


@dataclasses.dataclass(frozen=True)
class Partition:
    """Critical regions of all mode sequences (see the module docstring for the layout).

    ``offsets[i]:offsets[i+1]`` are the rows of region ``i`` in ``A``, ``b``;
    ``law[i]`` is ``[K | k]`` (2 x 8); ``modes[s]`` the mode sequence ``s``;
    ``tree`` the :class:`SearchTree` for the quadratic cost (``None``
    for the infinity norm, whose point location goes through the value function).
    """

    center: NDArray[np.float64]
    halfwidth: NDArray[np.float64]
    offsets: NDArray[np.int64]
    A: NDArray[np.float64]
    b: NDArray[np.float64]
    law: NDArray[np.float64]
    cost_linear: NDArray[np.float64]
    cost_constant: NDArray[np.float64]
    sequence: NDArray[np.int32]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    modes: NDArray[np.int32]
    header: Mapping[str, Any]
    tree: SearchTree | None
    cost_quadratic: NDArray[np.float64] | None = None

    @property
    def nregions(self) -> int:
        return int(self.sequence.shape[0])

    @property
    def digest(self) -> str:
        return str(self.header["digest"])

    def distinct_laws(self, decimals: int = 8) -> int:
        """Number of distinct first-move laws (rounded to ``decimals`` after scaling)."""
        scale = np.maximum(np.abs(self.law).max(axis=(0, 2)), 1.0)
        key = np.round(self.law / scale[None, :, None], decimals).reshape(self.nregions, -1)
        return int(np.unique(key, axis=0).shape[0])

    def region_rows(self, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s, e = self.offsets[i], self.offsets[i + 1]
        return self.A[s:e], self.b[s:e]

    def cost(self, i: int, th: NDArray[np.float64]) -> float:
        v = float(self.cost_linear[i] @ th + self.cost_constant[i])
        if self.cost_quadratic is not None:
            v += float(0.5 * th @ self.cost_quadratic[i] @ th)
        return v

    def normalize(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return (np.asarray(theta, dtype=float) - self.center) / self.halfwidth


def _content_digest(arrays: Mapping[str, NDArray[Any]]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_partition(path: str | Path, partition: Partition) -> None:
    """Write ``partition`` to ``path`` (compressed ``.npz``)."""
    arrays: dict[str, NDArray[Any]] = {name: getattr(partition, name) for name in _ARRAYS}
    if partition.cost_quadratic is not None:
        arrays["cost_quadratic"] = partition.cost_quadratic
    if partition.tree is not None:
        for name in _TREE:
            arrays["tree_" + name] = getattr(partition.tree, name)
    header = dict(partition.header)
    header["format_version"] = FORMAT_VERSION
    header["content_sha256"] = _content_digest(arrays)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, header=np.array(json.dumps(header, sort_keys=True)), **arrays)
    Path(path).write_bytes(buffer.getvalue())


def load_partition(path: str | Path, *, expected_digest: str | None = None,
                   expected_header: Mapping[str, Any] | None = None) -> Partition:
    """Read and verify a partition file.

    Parameters
    ----------
    path:
        The ``.npz`` file written by :func:`save_partition`.
    expected_digest:
        Digest of the model, configuration and solver version the caller needs;
        ``None`` skips the check.
    expected_header:
        Header fields (``config``, ``model_sha256``, ``solver_version``) of the
        caller, used to say what differs when the digest does not match.

    Raises
    ------
    PartitionFormatError
        Missing, truncated, corrupt, or not a partition.
    PartitionMismatchError
        Built for another model, configuration or solver version.
    """
    name = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise PartitionFormatError(name, f"cannot be read ({exc.strerror or exc})") from None
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            contents = {key: data[key] for key in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zipfile.LargeZipFile) as exc:
        raise PartitionFormatError(
            name, f"not a readable .npz archive, truncated or corrupt ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # zlib.error and other decoder failures of a damaged member
        raise PartitionFormatError(name, f"corrupt archive member ({type(exc).__name__}: {exc})") from None
    if "header" not in contents:
        raise PartitionFormatError(name, "no 'header' entry; not an explicit MPC partition")
    try:
        header = json.loads(str(contents.pop("header")))
    except (ValueError, TypeError) as exc:
        raise PartitionFormatError(name, f"header is not valid JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format_version") != FORMAT_VERSION:
        version = header.get("format_version") if isinstance(header, dict) else None
        raise PartitionFormatError(name, f"format version {version!r}, this code reads {FORMAT_VERSION}")
    tree_names = tuple("tree_" + t for t in _TREE)
    expected_arrays = _ARRAYS + (tree_names if any(k in contents for k in tree_names) else ())
    missing = [k for k in expected_arrays if k not in contents]
    if missing:
        raise PartitionFormatError(name, f"missing arrays {', '.join(missing)}")
    if _content_digest(contents) != header.get("content_sha256"):
        raise PartitionFormatError(name, "array contents do not match their recorded SHA-256 (corrupt file)")
    if expected_digest is not None and header.get("digest") != expected_digest:
        raise PartitionMismatchError(name, expected_digest, str(header.get("digest")),
                                     _differences(header, expected_header or {}))
    tree = SearchTree(**{t: contents["tree_" + t] for t in _TREE}) if "tree_plane" in contents else None
    partition = Partition(header=header, cost_quadratic=contents.get("cost_quadratic"), tree=tree,
                          **{k: contents[k] for k in _ARRAYS})
    _check_shapes(name, partition)
    return partition


def _differences(found: Mapping[str, Any], expected: Mapping[str, Any]) -> list[str]:
    out = []
    if "solver_version" in expected and found.get("solver_version") != expected["solver_version"]:
        out.append(f"solver version {found.get('solver_version')!r} in the file, {expected['solver_version']!r} here")
    if "model_sha256" in expected and found.get("model_sha256") != expected["model_sha256"]:
        out.append("the design model (plant parameters) differs")
    fc, ec = found.get("config", {}), expected.get("config", {})
    for key in sorted(set(fc) | set(ec)):
        if fc.get(key) != ec.get(key):
            out.append(f"config {key} is {fc.get(key)!r} in the file, {ec.get(key)!r} here")
    return out


def _check_shapes(name: str, p: Partition) -> None:
    n = p.nregions
    ok = (p.offsets.shape == (n + 1,) and p.law.shape[0] == n and p.cost_linear.shape[0] == n
          and p.cost_constant.shape == (n,) and p.lower.shape[0] == n and p.upper.shape[0] == n
          and p.A.shape[0] == p.b.shape[0] and int(p.offsets[-1]) == p.A.shape[0] and n > 0
          and int(p.sequence.max()) < p.modes.shape[0] and p.sequence.min() >= 0)
    if ok and p.tree is not None:
        t = p.tree
        ok = (t.left.shape == t.plane.shape == t.right.shape
              and int(t.leaf_offsets[-1]) == t.leaf_regions.shape[0]
              and (t.leaf_regions.size == 0 or (t.leaf_regions.min() >= 0 and t.leaf_regions.max() < n))
              and (t.plane.size == 0 or t.plane.max() < t.planes_b.shape[0]))
    if not ok:
        raise PartitionFormatError(name, "inconsistent array shapes")
