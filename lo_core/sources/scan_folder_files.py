"""A folder of scans' files and their stamps: which scan files (name order, numbers as numbers), the
poses and times files beside them, and stamps from a times file or from the names.
"""

from __future__ import annotations

import re
from datetime import datetime, timezone
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np
import yaml

from lo_core.types import NS_PER_S

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")

SCAN_SUBFOLDERS = ("velodyne", "scans", "clouds")

#: epoch stamps in file names and times files: the unit is told by magnitude,
#: each range covering the years 1973..5138 in its unit
STAMP_UNITS = (("s", 1e8, 1e11, NS_PER_S), ("ms", 1e11, 1e14, 1_000_000), ("us", 1e14, 1e17, 1_000), ("ns", 1e17, 1e20, 1))

class ScanFolderError(ValueError):
    """A folder of scans that cannot be read; the message names the file at fault."""


def natural_key(name: str) -> tuple:
    """Sort key comparing runs of digits as numbers: ``scan_2`` < ``scan_10``."""
    # re.split with a group alternates text, digits, text...: equal positions hold equal types
    parts = re.split(r"(\d+)", name)
    return tuple(int(p) if i % 2 else p.lower() for i, p in enumerate(parts)), name


def sort_scan_files(files: list[Path]) -> list[Path]:
    """Numeric names (stamps or indices) by value, anything else in natural order."""
    values = [_number(f.stem) for f in files]
    if files and all(v is not None for v in values):
        return [f for _, f in sorted(zip(values, files), key=lambda vf: (vf[0], vf[1].name))]
    return sorted(files, key=lambda f: natural_key(f.name))


def _number(text: str) -> Decimal | None:
    if not re.fullmatch(r"\d+(\.\d+)?", text):
        return None
    return Decimal(text)


def _scan_files_in(directory: Path) -> list[Path]:
    return [f for f in directory.iterdir() if f.suffix.lower() in SCAN_SUFFIXES and f.is_file()]


def _is_lobench_folder(path: Path) -> bool:
    meta = path / "sequence.yaml"
    if not meta.is_file():
        return False
    try:
        data = yaml.safe_load(meta.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and str(data.get("format", "")).startswith("lobench-folder")


def find_scan_files(path: Path) -> tuple[Path, list[Path]]:
    """(folder holding the scans, sorted scan files); the folder itself first, then its scan subfolders."""
    for directory in (path, *(path / name for name in SCAN_SUBFOLDERS)):
        if directory.is_dir():
            files = _scan_files_in(directory)
            if files:
                return directory, sort_scan_files(files)
    return path, []


def is_scan_folder(path: Path | str) -> bool:
    """A directory with scan files, directly or in a scan subfolder, that is not a lo-bench folder."""
    path = Path(path)
    if not path.is_dir() or _is_lobench_folder(path):
        return False
    return bool(find_scan_files(path)[1])


def _stamp_unit(value: Decimal) -> tuple[str, int] | None:
    for unit, lo, hi, unit_ns in STAMP_UNITS:
        if lo <= value < hi:
            return unit, unit_ns
    return None


def stamps_from_names(files: list[Path]) -> tuple[np.ndarray, str] | None:
    """Stamps (int64 ns) when every file name is an epoch stamp in one unit, increasing.

    A name like ``1600000000.123456789`` is seconds; a whole number is s, ms,
    us or ns by its magnitude (:data:`STAMP_UNITS`). Index names such as
    KITTI's ``000042`` are too small to be stamps and give None.
    """
    values = [_number(f.stem) for f in files]
    if not files or any(v is None for v in values):
        return None
    units = {_stamp_unit(v) for v in values}
    if len(units) != 1 or None in units:
        return None
    unit, unit_ns = units.pop()
    if unit != "s" and any(v != v.to_integral_value() for v in values):
        return None
    stamps = np.array([int(v * unit_ns) for v in values], dtype=np.int64)
    if len(stamps) > 1 and (np.diff(stamps) <= 0).any():
        return None
    return stamps, f"from the file names ({unit} since the epoch)"


def _parse_time(path: Path, line_number: int, text: str) -> int:
    """One stamp: seconds (any decimal/exponent form), or a whole number of ms/us/ns by magnitude."""
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise ScanFolderError(f"{path}:{line_number}: cannot parse time {text!r} as a number") from None
    if not value.is_finite():
        raise ScanFolderError(f"{path}:{line_number}: non-finite time {text!r}")
    unit_ns = NS_PER_S
    if re.fullmatch(r"\d+", text):
        found = _stamp_unit(value)
        unit_ns = found[1] if found else NS_PER_S
    return int((value * unit_ns).to_integral_value())


def _parse_datetime(path: Path, line_number: int, day: str, clock: str) -> int:
    """``2011-09-26 13:02:25.964389445`` (KITTI raw), UTC, to the nanosecond."""
    whole, _, fraction = clock.partition(".")
    try:
        moment = datetime.strptime(f"{day} {whole}", "%Y-%m-%d %H:%M:%S").replace(tzinfo=timezone.utc)
        nanoseconds = int((fraction or "0").ljust(9, "0")[:9])
    except ValueError:
        raise ScanFolderError(f"{path}:{line_number}: cannot parse {day} {clock!r} as a date and time") from None
    return int(moment.timestamp()) * NS_PER_S + nanoseconds


def read_times(path: Path, files: list[Path]) -> np.ndarray:
    """Scan stamps (int64 ns, one per file of ``files``) from a times file.

    Accepted, one scan a line (blank and ``#`` lines skipped):

    * ``STAMP``: one per scan, in scan order (KITTI odometry ``times.txt``).
      Seconds, e.g. ``0.103``, ``1.036e-01``, ``1600000000.123456789``; a
      whole number of 11+ digits is ms, us or ns since the epoch by magnitude.
    * ``INDEX STAMP``: INDEX is the number in the scan's file name
      (``000012.bin`` is 12) or, when those do not all appear, the scan's
      0-based position in name order. Every scan needs exactly one line.
    * ``YYYY-MM-DD HH:MM:SS.fffffffff``: KITTI raw ``timestamps.txt``, UTC.
    """
    rows: list[tuple[int, str | None, int]] = []  # (line, index text, stamp)
    with open(path) as stream:
        for line_number, line in enumerate(stream, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            parts = text.replace(",", " ").split()
            if len(parts) == 1:
                rows.append((line_number, None, _parse_time(path, line_number, parts[0])))
            elif len(parts) == 2 and re.fullmatch(r"\d{4}-\d\d-\d\d", parts[0]):
                rows.append((line_number, None, _parse_datetime(path, line_number, *parts)))
            elif len(parts) == 2:
                if not re.fullmatch(r"\d+", parts[0]):
                    raise ScanFolderError(f"{path}:{line_number}: index {parts[0]!r} is not a whole number")
                rows.append((line_number, parts[0], _parse_time(path, line_number, parts[1])))
            else:
                raise ScanFolderError(
                    f"{path}:{line_number}: expected STAMP, INDEX STAMP or a date and time, found {len(parts)} columns"
                )
    if not rows:
        raise ScanFolderError(f"{path}: holds no times")
    if len({r[1] is None for r in rows}) > 1:
        raise ScanFolderError(f"{path}: mixes lines with and without an index")
    if rows[0][1] is None:
        if len(rows) != len(files):
            raise ScanFolderError(f"{path}: {len(rows)} times for {len(files)} scan files in {files[0].parent}")
        stamps = np.array([r[2] for r in rows], dtype=np.int64)
        lines = [r[0] for r in rows]
    else:
        stamps, lines = _indexed_times(path, rows, files)
    steps = np.diff(stamps)
    if (steps <= 0).any():
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ScanFolderError(f"{path}:{lines[k]}: time of scan {files[k].name} is not after that of {files[k - 1].name}")
    return stamps


def _indexed_times(path: Path, rows, files: list[Path]) -> tuple[np.ndarray, list[int]]:
    by_index: dict[int, tuple[int, int]] = {}
    for line_number, index, stamp in rows:
        if int(index) in by_index:
            raise ScanFolderError(f"{path}:{line_number}: index {index} repeats line {by_index[int(index)][0]}")
        by_index[int(index)] = (line_number, stamp)
    names = [_number(f.stem) for f in files]
    if all(n is not None and n == n.to_integral_value() and int(n) in by_index for n in names):
        keys = [int(n) for n in names]
    elif all(k in by_index for k in range(len(files))):
        keys = list(range(len(files)))
    else:
        missing = next(f.name for k, f in enumerate(files) if k not in by_index)
        raise ScanFolderError(
            f"{path}: no line for scan {missing}; indices must be the numbers in the file names "
            f"or the 0-based scan positions ({len(by_index)} lines for {len(files)} scans)"
        )
    return np.array([by_index[k][1] for k in keys], dtype=np.int64), [by_index[k][0] for k in keys]
