"""Reading and writing trajectory files: evalio CSV, TUM and KITTI.

* **evalio CSV**: a ``# ``-prefixed YAML header (the trajectory's metadata),
  the line ``# timestamp, x, y, z, qx, qy, qz, qw``, then one row per pose,
  ``sec.nsec,x,y,z,qx,qy,qz,qw``. evalio's ``Trajectory.from_file`` loads it
  when the header comes from :func:`experiment_header` or
  :func:`ground_truth_header`.
* **TUM**: ``timestamp tx ty tz qx qy qz qw`` separated by single spaces,
  stamps in seconds; ``#`` lines are comments.
* **KITTI**: the first three rows of each pose matrix, 12 numbers a line,
  row-major, no stamps. Stamps come from a times file (one float seconds a
  line, as KITTI's ``times.txt``) or, without one, are 0.1 s apart from 0.

Readers validate as they go and raise :class:`TrajectoryFileError` naming
the file and line. Writers refuse poses they could not read back and write
atomically, so a failed write never leaves a partial file behind.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np
import yaml

import lo_core
from lo_core.atomic import replaced_file
from lo_core.se3 import poses_from_tq, poses_to_tq
from lo_core.types import NS_PER_S, Trajectory

FORMATS = ("evalio", "tum", "kitti")
EXPERIMENT_STATUSES = ("complete", "fail", "started", "not_run")
EVALIO_COLUMNS_LINE = "# timestamp, x, y, z, qx, qy, qz, qw"
KITTI_DEFAULT_PERIOD_NS = NS_PER_S // 10

_QUATERNION_NORM_TOLERANCE = 1e-3
_ROTATION_TOLERANCE = 1e-3
_ROTATION_EXACT = 1e-12
_SUFFIX_FORMATS = {".csv": "evalio", ".tum": "tum", ".txt": "tum", ".kitti": "kitti"}

PathLike = str | os.PathLike[str]


class TrajectoryFileError(ValueError):
    """A trajectory file that cannot be read, located to one line."""

    def __init__(self, path: PathLike, line_number: int, message: str):
        super().__init__(f"{path}:{line_number}: {message}")
        self.path = Path(path)
        self.line_number = line_number
        self.message = message


# ----------------------------------------------------------------- metadata


def experiment_header(
    name: str,
    sequence: str,
    sequence_length: int,
    pipeline: str,
    pipeline_version: str,
    params: dict[str, Any],
    status: str = "complete",
    total_elapsed: float | None = None,
    max_elapsed: float | None = None,
    extras: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Metadata of an estimated trajectory, in evalio's ``Experiment`` schema.

    evalio rejects unknown top-level keys, so lo-bench's own fields (its
    version plus ``extras``) go under ``pipeline_params["lobench"]``.
    """
    if status not in EXPERIMENT_STATUSES:
        raise ValueError(f"status must be one of {EXPERIMENT_STATUSES}, got {status!r}")
    if "lobench" in params:
        raise ValueError("pipeline params may not use the reserved key 'lobench'")
    lobench = {"version": lo_core.__version__, **(extras or {})}
    return {
        "type": "experiment",
        "name": name,
        "sequence": sequence,
        "sequence_length": int(sequence_length),
        "pipeline": pipeline,
        "pipeline_version": pipeline_version,
        "pipeline_params": _plain({**params, "lobench": lobench}),
        "status": status,
        "total_elapsed": None if total_elapsed is None else float(total_elapsed),
        "max_elapsed": None if max_elapsed is None else float(max_elapsed),
    }


def ground_truth_header(sequence: str) -> dict[str, Any]:
    """Metadata of a ground-truth trajectory, in evalio's ``GroundTruth`` schema."""
    return {"type": "ground_truth", "sequence": sequence}


def _plain(value: Any) -> Any:
    """``value`` with numpy scalars and arrays turned into what YAML's safe dumper takes."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    return value


# ------------------------------------------------------------------ reading


def read_trajectory(
    path: PathLike, format: str = "auto", times_path: PathLike | None = None
) -> Trajectory:
    """Read a trajectory; ``format="auto"`` detects it from the content."""
    if format == "auto":
        format = detect_format(path)
    if format == "evalio":
        return read_evalio_csv(path)
    if format == "tum":
        return read_tum(path)
    if format == "kitti":
        return read_kitti(path, times_path)
    raise ValueError(f"unknown trajectory format {format!r}; expected auto or one of {FORMATS}")


def detect_format(path: PathLike) -> str:
    """``evalio`` for a commented header or commas, else ``tum``/``kitti`` by column count."""
    with open(path) as file:
        for line_number, line in enumerate(file, start=1):
            if line.startswith(EVALIO_COLUMNS_LINE):
                return "evalio"
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            if "," in text:
                return "evalio"
            columns = len(text.split())
            if columns == 8:
                return "tum"
            if columns == 12:
                return "kitti"
            raise TrajectoryFileError(
                path,
                line_number,
                f"cannot tell the format from {columns} columns "
                "(evalio CSV uses commas, TUM has 8 columns, KITTI 12)",
            )
    raise TrajectoryFileError(path, 1, "file holds no poses")


def read_evalio_csv(path: PathLike) -> Trajectory:
    """Read an evalio trajectory CSV; metadata is its YAML header ({} if none)."""
    header_lines: list[str] = []
    header_line_numbers: list[int] = []

    def collect_header(line_number: int, text: str) -> None:
        if text.startswith(EVALIO_COLUMNS_LINE):
            return
        body = text[1:]
        header_lines.append(body[1:] if body.startswith(" ") else body)
        header_line_numbers.append(line_number)

    stamps_ns, rows = _read_rows(path, _split_commas, 8, collect_header)
    metadata = _parse_header(path, header_line_numbers, "\n".join(header_lines))
    return Trajectory(stamps_ns, poses_from_tq(rows), metadata)


def read_tum(path: PathLike) -> Trajectory:
    """Read a TUM file: ``timestamp tx ty tz qx qy qz qw`` per line."""
    stamps_ns, rows = _read_rows(path, str.split, 8)
    return Trajectory(stamps_ns, poses_from_tq(rows))


def read_kitti(path: PathLike, times_path: PathLike | None = None) -> Trajectory:
    """Read KITTI poses; stamps from ``times_path``, else 0.1 s apart from 0."""
    rows, line_numbers = _read_numbers(path, 12)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    poses[:, :3, :3] = _nearest_rotations(path, line_numbers, poses[:, :3, :3])
    if times_path is None:
        stamps_ns = np.arange(len(poses), dtype=np.int64) * KITTI_DEFAULT_PERIOD_NS
    else:
        stamps_ns = _read_times(times_path, len(poses))
    return Trajectory(stamps_ns, poses)


def _read_rows(
    path: PathLike,
    split: Callable[[str], list[str]],
    columns: int,
    on_comment: Callable[[int, str], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (int ns) and the remaining numbers of stamped rows, validated."""
    stamps: list[int] = []
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for line_number, text in _data_lines(path, on_comment):
        fields = split(text)
        _check_column_count(path, line_number, fields, columns)
        stamp_ns = _parse_stamp_ns(path, line_number, fields[0])
        if stamps and stamp_ns <= stamps[-1]:
            previous = "equal to" if stamp_ns == stamps[-1] else "earlier than"
            raise TrajectoryFileError(
                path,
                line_number,
                f"stamp {fields[0]} is {previous} the stamp on line {line_numbers[-1]}; "
                "stamps must be strictly increasing",
            )
        row = _parse_floats(path, line_number, fields[1:])
        _check_quaternion(path, line_number, row[3:7])
        stamps.append(stamp_ns)
        rows.append(row)
        line_numbers.append(line_number)
    if not rows:
        raise TrajectoryFileError(path, 1, "file holds no poses")
    return np.array(stamps, dtype=np.int64), np.array(rows, dtype=np.float64)


def _read_numbers(path: PathLike, columns: int) -> tuple[np.ndarray, list[int]]:
    """Rows of ``columns`` whitespace-separated numbers and their line numbers."""
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for line_number, text in _data_lines(path):
        fields = text.split()
        _check_column_count(path, line_number, fields, columns)
        rows.append(_parse_floats(path, line_number, fields))
        line_numbers.append(line_number)
    if not rows:
        raise TrajectoryFileError(path, 1, "file holds no poses")
    return np.array(rows, dtype=np.float64), line_numbers


def _read_times(path: PathLike, expected: int) -> np.ndarray:
    stamps: list[int] = []
    last_line = 0
    for line_number, text in _data_lines(path):
        fields = text.split()
        _check_column_count(path, line_number, fields, 1)
        stamp_ns = _parse_stamp_ns(path, line_number, fields[0])
        if stamps and stamp_ns <= stamps[-1]:
            raise TrajectoryFileError(
                path, line_number, f"time {fields[0]} is not after the previous time"
            )
        stamps.append(stamp_ns)
        last_line = line_number
    if len(stamps) != expected:
        raise TrajectoryFileError(
            path, max(last_line, 1), f"times file holds {len(stamps)} times for {expected} poses"
        )
    return np.array(stamps, dtype=np.int64)


def _data_lines(
    path: PathLike, on_comment: Callable[[int, str], None] | None = None
) -> Iterable[tuple[int, str]]:
    """(line number, stripped text) of non-blank, non-comment lines."""
    with open(path) as file:
        for line_number, line in enumerate(file, start=1):
            text = line.strip()
            if not text:
                continue
            if text.startswith("#"):
                if on_comment is not None:
                    on_comment(line_number, line.rstrip("\r\n"))
                continue
            yield line_number, text


def _split_commas(text: str) -> list[str]:
    return [field.strip() for field in text.split(",")]


def _check_column_count(path: PathLike, line_number: int, fields: list[str], columns: int) -> None:
    if len(fields) != columns:
        raise TrajectoryFileError(
            path, line_number, f"expected {columns} columns, found {len(fields)}"
        )


def _parse_floats(path: PathLike, line_number: int, fields: list[str]) -> list[float]:
    values = []
    for field in fields:
        try:
            value = float(field)
        except ValueError:
            raise TrajectoryFileError(
                path, line_number, f"cannot parse {field!r} as a number"
            ) from None
        if not math.isfinite(value):
            raise TrajectoryFileError(path, line_number, f"non-finite value {field!r}")
        values.append(value)
    return values


#: seconds since the epoch an int64 of nanoseconds can hold (2262-04-11)
MAX_STAMP_S = Decimal(2**63 - 1).scaleb(-9).to_integral_value(rounding="ROUND_FLOOR")


def _parse_stamp_ns(path: PathLike, line_number: int, field: str) -> int:
    """Seconds text -> integer nanoseconds, exactly (no float rounding)."""
    try:
        seconds = Decimal(field)
    except InvalidOperation:
        raise TrajectoryFileError(
            path, line_number, f"cannot parse stamp {field!r} as a number"
        ) from None
    if not seconds.is_finite():
        raise TrajectoryFileError(path, line_number, f"non-finite stamp {field!r}")
    # checked before scaling: 1e999990 would take minutes to expand, and past int64 a stamp is no time
    if not abs(seconds) <= MAX_STAMP_S:
        raise TrajectoryFileError(path, line_number, f"stamp {field[:40]!r} is beyond the year 2262 "
                                  f"({MAX_STAMP_S} s, the last nanosecond an int64 holds)")
    return int(seconds.scaleb(9).to_integral_value(ROUND_HALF_EVEN))


def _check_quaternion(path: PathLike, line_number: int, quaternion: list[float]) -> None:
    # Small deviations pass: rotation_from_quat normalises when building the pose.
    norm = math.sqrt(sum(q * q for q in quaternion))
    if abs(norm - 1.0) > _QUATERNION_NORM_TOLERANCE:
        raise TrajectoryFileError(path, line_number, f"quaternion norm is {norm:.6g}, not 1")


def _nearest_rotations(path: PathLike, line_numbers: list[int], matrices: np.ndarray) -> np.ndarray:
    """Project near-rotations onto SO(3); refuse anything further off."""
    gram = np.einsum("nji,njk->nik", matrices, matrices)
    deviation = np.abs(gram - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((deviation > _ROTATION_TOLERANCE) | (np.linalg.det(matrices) < 0.0))
    if bad.size:
        raise TrajectoryFileError(
            path, line_numbers[bad[0]], "the 3x3 block is not a rotation matrix"
        )
    # Leave full-precision files bit-exact; only project the visibly rounded ones.
    rounded = deviation >= _ROTATION_EXACT
    out = matrices.copy()
    if rounded.any():
        u, _, vt = np.linalg.svd(matrices[rounded])
        out[rounded] = u @ vt
    return out


def _parse_header(path: PathLike, line_numbers: list[int], text: str) -> dict[str, Any]:
    if not text.strip():
        return {}
    try:
        metadata = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        yaml_line = min(mark.line, len(line_numbers) - 1) if mark is not None else 0
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise TrajectoryFileError(
            path, line_numbers[yaml_line], f"header is not valid YAML: {problem}"
        ) from None
    if not isinstance(metadata, dict):
        raise TrajectoryFileError(path, line_numbers[0], "header is not a YAML mapping")
    return metadata


# ------------------------------------------------------------------ writing


def write_trajectory(
    trajectory: Trajectory, path: PathLike, format: str = "auto"
) -> None:
    """Write a trajectory; ``format="auto"`` picks by extension (.csv, .tum/.txt, .kitti)."""
    if format == "auto":
        suffix = Path(path).suffix.lower()
        if suffix not in _SUFFIX_FORMATS:
            raise ValueError(
                f"{path}: cannot pick a format from suffix {suffix!r}; "
                f"use one of {sorted(_SUFFIX_FORMATS)} or pass format"
            )
        format = _SUFFIX_FORMATS[suffix]
    if format == "evalio":
        write_evalio_csv(trajectory, path)
    elif format == "tum":
        write_tum(trajectory, path)
    elif format == "kitti":
        write_kitti(trajectory, path)
    else:
        raise ValueError(f"unknown trajectory format {format!r}; expected auto or one of {FORMATS}")


def write_evalio_csv(trajectory: Trajectory, path: PathLike) -> None:
    """Write an evalio CSV; the metadata dict becomes the YAML header (none if empty)."""
    _check_writable(trajectory, path)
    header = ""
    if trajectory.metadata:
        dumped = yaml.safe_dump(_plain(trajectory.metadata), sort_keys=False)
        header = "".join(f"# {line}\n" for line in dumped.splitlines())
    rows = poses_to_tq(np.ascontiguousarray(trajectory.poses)).tolist()
    lines = (
        f"{format_stamp(stamp)},{','.join(map(repr, row))}\n"
        for stamp, row in zip(trajectory.stamps_ns.tolist(), rows)
    )
    write_lines_atomically(path, [header, EVALIO_COLUMNS_LINE + "\n"], lines)


def write_tum(trajectory: Trajectory, path: PathLike) -> None:
    """Write TUM: stamps with 9 decimals, single spaces, no header (evo splits on each space)."""
    _check_writable(trajectory, path)
    rows = poses_to_tq(np.ascontiguousarray(trajectory.poses)).tolist()
    lines = (
        f"{format_stamp(stamp)} {' '.join(map(repr, row))}\n"
        for stamp, row in zip(trajectory.stamps_ns.tolist(), rows)
    )
    write_lines_atomically(path, [], lines)


def write_kitti(
    trajectory: Trajectory, path: PathLike, times_path: PathLike | None = None
) -> None:
    """Write KITTI poses; stamps go to ``times_path`` if given, else are dropped."""
    _check_writable(trajectory, path)
    rows = trajectory.poses[:, :3, :].reshape(-1, 12).tolist()
    write_lines_atomically(path, [], (" ".join(map(repr, row)) + "\n" for row in rows))
    if times_path is not None:
        stamps = trajectory.stamps_ns.tolist()
        write_lines_atomically(times_path, [], (format_stamp(stamp) + "\n" for stamp in stamps))


def _check_writable(trajectory: Trajectory, path: PathLike) -> None:
    """Refuse what the readers would reject, before anything touches the disk."""
    if len(trajectory) == 0:
        raise ValueError(f"{path}: refusing to write an empty trajectory")
    finite = np.isfinite(trajectory.poses).all(axis=(1, 2))
    if not finite.all():
        index = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{path}: pose {index} has non-finite values; nothing written")
    steps = np.diff(trajectory.stamps_ns)
    if (steps <= 0).any():
        index = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ValueError(f"{path}: stamp {index} is not after stamp {index - 1}; nothing written")


def format_stamp(stamp_ns: int) -> str:
    sign = "-" if stamp_ns < 0 else ""
    seconds, nanoseconds = divmod(abs(stamp_ns), NS_PER_S)
    return f"{sign}{seconds}.{nanoseconds:09d}"


def write_lines_atomically(path: PathLike, head: list[str], lines: Iterable[str]) -> None:
    """Write to a temporary file beside ``path``, then rename it into place."""
    with replaced_file(path, binary=False) as file:
        file.writelines(head)
        file.writelines(lines)
