"""The paper's seven public datasets (Table I) as catalogue sequences.

Each dataset module defines topics, sensor parameters, calibration, file names
and the native ground-truth format of the sequences the paper ran; this
module finds their files (:func:`availability`), opens them as sequences
(:func:`open_public`) and validates them (:func:`check`). Catalogue names are
``<dataset>/<sequence>``, e.g. ``hilti_2022/basement_2``; files live in
``$LOBENCH_DATA/<dataset>/<sequence>/`` or in evalio's
``$EVALIO_DATA/<dataset>/<sequence>/`` (see :mod:`lo_core.datasets.base`).
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from lo_core.datasets import (
    botanic_garden,
    helipr,
    hilti_2022,
    multi_campus,
    newer_college_2020,
    newer_college_2021,
    oxford_spires,
)
from lo_core.datasets.base import (
    DATA_ENV,
    DEFAULT_DATA_ROOT,
    EVALIO_ENV,
    DatasetDefinition,
    DatasetFilesMissing,
    DatasetFormatError,
    Location,
    SensorSetup,
    SequenceFiles,
    data_roots,
    locate,
)
from lo_core.sequence import Sequence
from lo_core.sources.bag_files import bag_paths, open_reader
from lo_core.sources.rosbag import RosbagSequence
from lo_core.types import NS_PER_S, Scan

__all__ = [
    "DATASETS", "DatasetBagSequence", "DatasetDefinition", "DatasetFilesMissing", "DatasetFormatError",
    "Location", "SensorSetup", "SequenceFiles", "UnknownPublicSequence", "availability", "check", "data_roots",
    "describe", "file_stamps", "lookup", "open_public", "public_sequence_names", "public_sequences",
]


class DatasetBagSequence(RosbagSequence):
    """A RosbagSequence read the way the dataset definition says.

    * ``imu_T_lidar`` is the definition's: RosbagSequence prefers a bag's
      ``/tf_static`` to a given extrinsic, but for the public datasets the
      definition's calibration (the one evalio and the paper use) must win.
    * ``times_from_sweep_start``: the clouds are stamped at the end of the sweep
      but their per-point times count from its start (Multi-Campus). RosbagSequence
      takes times as offsets from the stamp and moves them forward one sweep with
      it; that move is undone.
    """

    def __init__(self, paths, *, imu_T_lidar: np.ndarray, times_from_sweep_start: bool = False, **options):
        super().__init__(paths, imu_T_lidar=imu_T_lidar, **options)
        self.imu_T_lidar = np.array(imu_T_lidar, dtype=np.float64)
        self.times_from_sweep_start = times_from_sweep_start and self.stamp_at == "end"

    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        shift = round(self.lidar.sweep_seconds * NS_PER_S) / NS_PER_S
        for scan in super().scans(limit):
            if self.times_from_sweep_start:
                scan.t = scan.t - shift
            yield scan

    def source_notes(self) -> dict[str, str]:
        notes = {**super().source_notes(), "extrinsic": f"{self.dataset} dataset definition"}
        if self.times_from_sweep_start:
            notes["point_time"] = notes.get("point_time", "per-point field") + \
                ", counting from the sweep start though the stamp marks its end"
        return notes


#: the datasets of the paper's Table I, in its order
DATASETS: dict[str, DatasetDefinition] = {
    d.name: d
    for d in [
        newer_college_2020.DATASET,
        newer_college_2021.DATASET,
        hilti_2022.DATASET,
        oxford_spires.DATASET,
        multi_campus.DATASET,
        helipr.DATASET,
        botanic_garden.DATASET,
    ]
}


class UnknownPublicSequence(LookupError):
    def __init__(self, name: str):
        super().__init__(
            f"{name!r} is not a public-dataset sequence; known: {', '.join(public_sequence_names())}"
        )


def public_sequence_names() -> list[str]:
    return [f"{d.name}/{s}" for d in DATASETS.values() for s in d.sequences]


def lookup(name: str) -> tuple[DatasetDefinition, str]:
    """``"hilti_2022/basement_2"`` -> (its dataset definition, ``"basement_2"``)."""
    dataset, _, sequence = name.partition("/")
    definition = DATASETS.get(dataset)
    if definition is None or sequence not in definition.sequences:
        raise UnknownPublicSequence(name)
    return definition, sequence


def _where_to_put(location: Location) -> str:
    return (f"Put the files in {location.looked_at[0]} (${DATA_ENV}, default {DEFAULT_DATA_ROOT}),"
            f" or set ${EVALIO_ENV} to an evalio data directory that holds them.")


def availability(name: str) -> dict[str, Any]:
    """Whether a sequence's files are here, which are missing, and where it looked. Only stats files."""
    definition, sequence = lookup(name)
    location = locate(definition, sequence)
    return {
        "name": name,
        "status": "present" if location.present else "missing",
        "path": str(location.folder),
        "root": location.root_variable,
        "files": location.files,
        "missing": location.missing,
        "looked_at": [str(p) for p in location.looked_at],
    }


def file_stamps(name: str) -> tuple[tuple[str, int, int], ...]:
    """(file, size, modification time) of a public-dataset sequence's present files; () for any other
    name. What changes when the data does, at the cost of a few stats rather than hashing the bags."""
    try:
        found = availability(name)
    except UnknownPublicSequence:
        return ()
    folder = Path(found["path"])
    stamps = []
    for file, present in sorted(found["files"].items()):
        if present:
            stat = (folder / file).stat()
            stamps.append((file, stat.st_size, stat.st_mtime_ns))
    return tuple(stamps)


def describe(name: str) -> dict[str, Any]:
    """Static facts of a sequence plus its availability, without opening any file."""
    definition, sequence = lookup(name)
    setup = definition.setup_for(sequence)
    return {
        "name": name,
        "dataset": definition.name,
        "title": definition.title,
        "sensor": setup.lidar.model,
        "rows": setup.lidar.rows,
        "columns": setup.lidar.columns,
        "rate_hz": setup.lidar.rate_hz,
        "range_m": [setup.lidar.min_range, setup.lidar.max_range],
        "imu": setup.imu_model,
        "imu_rate_hz": setup.imu_noise.rate_hz,
        "stamp_at": definition.stamp_at,
        "lidar_topic": setup.lidar_topic,
        "imu_topic": setup.imu_topic,
        **availability(name),
    }


def _present_location(name: str) -> tuple[DatasetDefinition, str, Location]:
    definition, sequence = lookup(name)
    location = locate(definition, sequence)
    if not location.present:
        raise DatasetFilesMissing(name, location.folder, location.missing, location.looked_at,
                                  definition.how_to_obtain.replace("<sequence>", sequence), _where_to_put(location))
    return definition, sequence, location


def _bag_paths(files: SequenceFiles, folder: Path) -> list[Path]:
    return [folder if bag == "." else folder / bag for bag in files.bags]


def open_public(name: str) -> Sequence:
    """Open a public-dataset sequence; :class:`DatasetFilesMissing` says where to put absent files."""
    definition, sequence, location = _present_location(name)
    ground_truth = definition.ground_truth(sequence, location.folder)
    if definition.source == "helipr":
        return helipr.HeliprSequence(location.folder, name, ground_truth)
    setup = definition.setup_for(sequence)
    return DatasetBagSequence(
        _bag_paths(definition.sequences[sequence], location.folder),
        name=name,
        dataset=definition.name,
        lidar_topic=setup.lidar_topic,
        imu_topic=setup.imu_topic,
        ground_truth=ground_truth,
        imu_T_lidar=setup.imu_T_lidar,
        lidar=setup.lidar,
        imu_noise=setup.imu_noise,
        stamp_at=definition.stamp_at,
        times_from_sweep_start=definition.point_times_from == "start",
    )


def public_sequences() -> dict[str, partial]:
    """Catalogue provider: every sequence of the paper's datasets, present or not."""
    return {name: partial(open_public, name) for name in public_sequence_names()}


# ------------------------------------------------------------------ check


def check(name: str) -> dict[str, Any]:
    """Validate one sequence: files, topics and their message counts, ground truth, a first scan.

    Raises :class:`DatasetFilesMissing`, :class:`DatasetFormatError` or the
    reader's own error (a ``ValueError`` naming the file) at the first problem.
    """
    definition, sequence, location = _present_location(name)
    ground_truth = definition.ground_truth(sequence, location.folder)
    report: dict[str, Any] = {
        "name": name,
        "path": str(location.folder),
        "root": location.root_variable,
        "files": sorted(location.files),
        "ground_truth": {
            "poses": len(ground_truth),
            "start_s": ground_truth.stamps_ns[0] / NS_PER_S,
            "end_s": ground_truth.stamps_ns[-1] / NS_PER_S,
        },
    }
    if definition.source == "helipr":
        seq = helipr.HeliprSequence(location.folder, name, ground_truth)
        imu = seq.imu()
        report["topics"] = {helipr.SETUP.lidar_topic: seq.scan_count(), helipr.SETUP.imu_topic: len(imu)}
        span = (seq.scan_files[0][0], seq.scan_files[-1][0])
    else:
        setup = definition.setup_for(sequence)
        counts, span = _bag_topic_counts(_bag_paths(definition.sequences[sequence], location.folder),
                                         (setup.lidar_topic, setup.imu_topic))
        report["topics"] = counts
        seq = open_public(name)
    _check_overlap(location.folder / definition.sequences[sequence].ground_truth, ground_truth, span)
    first = next(iter(seq.scans(1)), None)
    if first is None:
        raise DatasetFormatError(f"{location.folder}: sequence yields no scans")
    report["scans"] = seq.scan_count()
    report["first_scan"] = {"stamp_s": first.stamp_ns / NS_PER_S, "points": len(first)}
    return report


def _bag_topic_counts(paths: list[Path], required: tuple[str, ...]) -> tuple[dict[str, int], tuple[int, int]]:
    """Message count of every topic in the bags (from their indexes) and the bags' time span."""
    paths = bag_paths(paths)
    with open_reader(paths) as reader:
        counts = {topic: info.msgcount for topic, info in reader.topics.items()}
        span = (reader.start_time, reader.end_time)
    where = ", ".join(str(p) for p in paths)
    for topic in required:
        if counts.get(topic, 0) == 0:
            present = ", ".join(f"{t} ({n})" for t, n in sorted(counts.items())) or "none"
            state = "has no messages" if topic in counts else "is not in the bag"
            raise DatasetFormatError(f"{where}: topic {topic} {state}; topics present: {present}")
    return counts, span


def _check_overlap(path: Path, ground_truth, span: tuple[int, int]) -> None:
    start, end = int(ground_truth.stamps_ns[0]), int(ground_truth.stamps_ns[-1])
    if end < span[0] or start > span[1]:
        raise DatasetFormatError(
            f"{path}: ground truth spans {start / NS_PER_S:.3f}-{end / NS_PER_S:.3f} s, "
            f"the recording {span[0] / NS_PER_S:.3f}-{span[1] / NS_PER_S:.3f} s: they do not overlap"
        )
