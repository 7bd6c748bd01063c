"""``sensor_msgs/PointCloud2`` decoded with a numpy structured dtype built from the message's own field
table (offsets, datatypes, ``point_step``, ``row_step``, endianness), organised (``height > 1``) or not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lo_core.sources.bag_files import BagFormatError, header_stamp_ns
from lo_core.sources.scan_layout import INTENSITY_FIELDS, RING_FIELDS, TIME_FIELDS, find_field, valid_returns

#: PointField datatype -> numpy type: sensor_msgs/PointField's 1..8, and PCL's INT64/UINT64 (9, 10, since
#: PCL 1.12), which clouds converted with pcl_conversions carry for 64-bit fields such as epoch-ns times
FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8", 9: "i8", 10: "u8"}


@dataclass
class CloudArrays:
    """The fields of one PointCloud2 that a scan is made of, valid returns only."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    points: np.ndarray  # (N, 3) float64
    time_raw: np.ndarray | None
    time_field: str | None
    ring: np.ndarray | None  # ring field, or row of an organised cloud
    ring_field: str | None
    ring_source: str | None  # "field 'ring'", "row of the organised cloud"
    col: np.ndarray | None  # column of an organised cloud
    intensity: np.ndarray | None
    intensity_field: str | None


def cloud_dtype(fields, point_step: int, bigendian: bool, where: str) -> np.dtype:
    """A structured dtype reading one point of a PointCloud2 with these fields."""
    order = ">" if bigendian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if not f.name or f.name in names:
            continue  # unnamed padding, or a repeated name: the first one wins
        if f.datatype not in FIELD_TYPES:
            raise BagFormatError(f"{where}: field {f.name!r} has unknown PointField datatype {f.datatype}")
        base = np.dtype(order + FIELD_TYPES[f.datatype])
        count = max(int(f.count), 1)
        if f.offset + base.itemsize * count > point_step:
            raise BagFormatError(f"{where}: field {f.name!r} (offset {f.offset}) does not fit in point_step {point_step}")
        names.append(f.name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})


def decode_cloud(msg, where: str) -> CloudArrays:
    """Decode a deserialised PointCloud2 into arrays, dropping missing returns (zero or non-finite xyz)."""
    height, width, step = int(msg.height), int(msg.width), int(msg.point_step)
    names = [f.name for f in msg.fields]
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise BagFormatError(f"{where}: PointCloud2 has no {'/'.join(missing)} field; fields present: "
                             f"{', '.join(names) or 'none'}")
    dtype = cloud_dtype(msg.fields, step, bool(msg.is_bigendian), where)
    n = height * width
    data = np.asarray(msg.data, dtype=np.uint8)
    row_step = int(msg.row_step) or width * step
    if row_step < width * step or data.size < (height - 1) * row_step + width * step:
        raise BagFormatError(f"{where}: PointCloud2 data holds {data.size} bytes, {height} x {width} points of "
                             f"{step} bytes with row_step {row_step} need more")
    if row_step != width * step and height > 1:
        # rows padded to row_step: keep each row's points only
        data = np.ascontiguousarray(data[: height * row_step].reshape(height, row_step)[:, : width * step])
    cloud = np.frombuffer(data, dtype=dtype, count=n)

    points = np.empty((n, 3))
    points[:, 0], points[:, 1], points[:, 2] = cloud["x"], cloud["y"], cloud["z"]
    # missing returns go before the time field is read: their times (often 0) would mislead unit detection
    # integer takes: boolean indexing of an (N, 3) array is ~10x slower
    keep = np.flatnonzero(valid_returns(points))
    points = points.take(keep, axis=0)

    time_field = find_field(names, TIME_FIELDS)
    ring_field = find_field(names, RING_FIELDS)
    intensity_field = find_field(names, INTENSITY_FIELDS)
    ring = col = ring_source = None
    if ring_field is not None:
        ring, ring_source = _ring_labels(_scalar_field(cloud, ring_field, keep, where)), f"field {ring_field!r}"
    if height > 1:
        row = keep // width
        if ring is None:
            ring, ring_source = row.astype(np.int32), "row of the organised cloud"
        col = (keep - row * width).astype(np.int32)
    return CloudArrays(
        stamp_ns=header_stamp_ns(msg.header),
        frame_id=str(msg.header.frame_id).lstrip("/"),
        height=height,
        width=width,
        points=points,
        time_raw=None if time_field is None else _scalar_field(cloud, time_field, keep, where),
        time_field=time_field,
        ring=ring,
        ring_field=ring_field,
        ring_source=ring_source,
        col=col,
        intensity=None if intensity_field is None else _scalar_field(cloud, intensity_field, keep, where).astype(np.float32),
        intensity_field=intensity_field,
    )


def _scalar_field(cloud: np.ndarray, name: str, keep: np.ndarray, where: str) -> np.ndarray:
    values = cloud[name].take(keep, axis=0)
    if values.ndim != 1:
        raise BagFormatError(f"{where}: field {name!r} has {values.shape[1]} values a point, expected 1")
    return values.astype(values.dtype.newbyteorder("="))


def _ring_labels(values: np.ndarray) -> np.ndarray:
    """Ring labels as integers: some drivers store them as floats."""
    if values.dtype.kind == "f" and np.all(np.isfinite(values)) and np.all(values == np.round(values)):
        return values.astype(np.int32)
    return values


def columns_from_azimuth(clouds: list[CloudArrays]) -> int:
    """Columns of a sweep from the most common azimuth step between neighbours of a ring.

    Counting points per ring would undercount: every dropped return is a
    missing column. The median step is one column as long as most returns
    are present.
    """
    steps = []
    for c in clouds:
        if len(c.points) < 2:
            continue
        azimuth = np.arctan2(c.points[:, 1], c.points[:, 0])
        order = np.lexsort((azimuth, c.ring))
        same_ring = np.diff(c.ring[order]) == 0
        step = np.diff(azimuth[order])[same_ring]
        steps.append(step[step > 1e-6])  # a second return shares its column
    steps = np.concatenate(steps) if steps else np.zeros(0)
    if not len(steps):
        return max(int(np.bincount(c.ring).max()) for c in clouds if c.ring is not None and len(c.ring))
    return int(round(2.0 * np.pi / float(np.median(steps))))
