"""One scan file read as its raw fields: KITTI ``.bin``, ``.pcd`` (ascii, binary, binary_compressed) and
``.ply``; fields matched by name, case-insensitively.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lo_core.sources.scan_folder_files import SCAN_SUFFIXES, ScanFolderError
from lo_core.sources.scan_layout import RING_FIELDS, find_field


@dataclass
class RawCloud:
    """A scan file's fields as stored (lower-case names, 1-D arrays in file order)."""

    path: Path
    fields: dict[str, np.ndarray]
    dtypes: dict[str, str]  # field -> dtype as stored, for ``inspect``
    height: int = 1  # > 1: an organised cloud, rows of ``width`` points
    width: int = 0

    def __len__(self) -> int:
        return len(next(iter(self.fields.values()))) if self.fields else 0

    def first(self, candidates: tuple[str, ...]) -> str | None:
        return find_field(self.fields, candidates)


def read_cloud(path: Path | str) -> RawCloud:
    """Read one scan file; any failure is a :class:`ScanFolderError` naming it."""
    path = Path(path)
    suffix = path.suffix.lower()
    reader = {".bin": _read_bin, ".pcd": _read_pcd, ".ply": _read_ply}.get(suffix)
    if reader is None:
        raise ScanFolderError(f"{path}: not a scan file (expected one of {', '.join(SCAN_SUFFIXES)})")
    try:
        if path.stat().st_size == 0:  # an interrupted copy or recording, most often
            raise ScanFolderError(f"{path}: the file is empty (0 bytes)")
        cloud = reader(path)
    except ScanFolderError:
        raise
    except OSError as e:
        raise ScanFolderError(f"{path}: cannot read: {e.strerror or e}") from None
    except Exception as e:  # the libraries raise anything from ValueError to struct.error on corrupt files
        kind = suffix[1:].upper()
        raise ScanFolderError(f"{path}: not a readable {kind} file: {error_line(e)}") from None
    missing = [c for c in "xyz" if c not in cloud.fields]
    if missing:
        raise ScanFolderError(
            f"{path}: no {'/'.join(missing)} field; fields present: {', '.join(cloud.fields) or 'none'}"
        )
    return cloud


def error_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _read_bin(path: Path) -> RawCloud:
    size = path.stat().st_size
    if size % 16:
        raise ScanFolderError(
            f"{path}: {size} bytes is not a whole number of KITTI points (4 float32 x, y, z, intensity = 16 bytes)"
        )
    data = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    fields = {name: data[:, i] for i, name in enumerate(("x", "y", "z", "intensity"))}
    return RawCloud(path, fields, {name: "float32" for name in fields}, 1, len(data))


def _pcd_header(path: Path):
    """The PCD header (pypcd4's MetaData) and the byte offset of the data, checked against the file size."""
    from pydantic import ValidationError
    from pypcd4 import Encoding, MetaData

    lines = []
    with open(path, "rb") as stream:
        while len(lines) < 10:  # a PCD header has ten entries, DATA last
            raw = stream.readline()
            if not raw:
                break
            line = raw.decode("utf-8", "replace").strip()
            if line and not line.startswith("#"):
                lines.append(line)
                if line.upper().startswith("DATA"):
                    break
        offset = stream.tell()
    try:
        meta = MetaData.parse_header(lines)
    except ValidationError as e:
        problems = "; ".join(f"{'.'.join(map(str, err['loc'])).upper()}: {err['msg']}" for err in e.errors()[:3])
        raise ScanFolderError(f"{path}: not a PCD header ({problems})") from None
    if meta.data == Encoding.BINARY:
        need = meta.points * meta.build_dtype().itemsize
        have = path.stat().st_size - offset
        if have < need:
            raise ScanFolderError(
                f"{path}: binary data holds {have} bytes, POINTS {meta.points} need {need} (truncated?)"
            )
    return meta


def _read_pcd(path: Path) -> RawCloud:
    from pypcd4 import PointCloud

    _pcd_header(path)
    cloud = PointCloud.from_path(path)
    meta = cloud.metadata
    data = np.atleast_1d(cloud.pc_data)  # ascii with one point comes back 0-d
    if len(data) != meta.points:
        raise ScanFolderError(f"{path}: header says POINTS {meta.points} but the file holds {len(data)} (truncated?)")
    if meta.width * meta.height != meta.points:
        raise ScanFolderError(f"{path}: WIDTH {meta.width} x HEIGHT {meta.height} is not POINTS {meta.points}")
    fields, dtypes = {}, {}
    for name, count in zip(meta.fields, meta.count):
        if count != 1 or name.startswith("#"):
            continue  # padding ("_") and array fields carry nothing a scan uses
        fields.setdefault(name.lower(), data[name])
        dtypes.setdefault(name.lower(), str(data.dtype[name]))
    return RawCloud(path, fields, dtypes, meta.height, meta.width)


def _read_ply(path: Path) -> RawCloud:
    from plyfile import PlyData

    # memory-mapped binary reads whole arrays; without mmap plyfile parses row by row (300x slower)
    ply = PlyData.read(str(path))
    if not ply.elements:
        raise ScanFolderError(f"{path}: PLY file has no elements")
    names = [e.name for e in ply.elements]
    element = ply["vertex"] if "vertex" in names else ply.elements[0]
    data = element.data
    fields, dtypes = {}, {}
    for name in data.dtype.names:
        if data.dtype[name].kind == "O":
            continue  # list properties (faces)
        fields.setdefault(name.lower(), np.array(data[name]))  # a copy: the map must not outlive the call
        dtypes.setdefault(name.lower(), str(data.dtype[name].newbyteorder("=")))
    return RawCloud(path, fields, dtypes, 1, len(data))


def cloud_points(cloud: RawCloud) -> np.ndarray:
    return np.column_stack([cloud.fields[c].astype(np.float64) for c in "xyz"])


def cloud_ring(cloud: RawCloud) -> tuple[np.ndarray | None, str | None]:
    """(ring labels, where from): the ring field, else the row of an organised cloud."""
    name = cloud.first(RING_FIELDS)
    if name is not None:
        return cloud.fields[name], f"field {name!r}"
    if cloud.height > 1:
        return np.repeat(np.arange(cloud.height, dtype=np.int32), cloud.width), "row of the organised cloud"
    return None, None
