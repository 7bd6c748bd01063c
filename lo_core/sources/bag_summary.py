"""What ``lobench inspect`` shows of a bag: topics, types, counts, rates, and per PointCloud2 topic its
fields, per-point time and rings.
"""

from __future__ import annotations

import numpy as np

from lo_core.sources.bag_files import (
    POINTCLOUD2,
    BagFormatError,
    bag_label,
    reader_errors,
    failure_reason,
    bag_paths,
    open_reader,
    read_messages,
)
from lo_core.sources.pointcloud2 import decode_cloud
from lo_core.sources.rosbag import DEFAULT_RATE_HZ
from lo_core.sources.scan_layout import ScanLayoutError, point_times_seconds
from lo_core.types import NS_PER_S

_FIELD_TYPE_NAMES = {1: "int8", 2: "uint8", 3: "int16", 4: "uint16", 5: "int32", 6: "uint32", 7: "float32", 8: "float64",
                     9: "int64", 10: "uint64"}


def summarise_bag(paths, rate_messages: int = 100, clouds: int = 3) -> dict:
    """Topics, types, message counts, rates and, per PointCloud2 topic, its fields, per-point time and rings.

    Rates come from the record stamps of each topic's first ``rate_messages``
    messages; cloud details from its first ``clouds`` messages, so a summary
    stays quick on long recordings. Every message is read once (not decoded), to
    check it against the index: ``damaged`` lists each topic with fewer readable
    messages than its index lists, and where reading broke off.
    """
    paths = bag_paths(paths)
    label = bag_label(paths)
    out: dict = {"kind": "ros1 bag" if paths[0].suffix == ".bag" else "ros2 bag", "paths": [str(p) for p in paths]}
    with open_reader(paths) as reader:
        if out["kind"] == "ros2 bag":
            out["storage"] = sorted({_storage_of(r) for r in reader.readers})
        out["messages"] = reader.message_count
        out["duration_s"] = reader.duration / NS_PER_S if reader.message_count else 0.0
        out["start_ns"] = reader.start_time if reader.message_count else None
        topics = []
        for name, info in sorted(reader.topics.items()):
            stamps = []
            for _, stamp, _ in read_messages(reader, name, label, deserialise=False):
                stamps.append(stamp)
                if len(stamps) >= rate_messages:
                    break
            rate = (len(stamps) - 1) * NS_PER_S / (stamps[-1] - stamps[0]) if len(stamps) > 1 and stamps[-1] > stamps[0] else None
            entry = {"topic": name, "type": info.msgtype, "messages": info.msgcount, "rate_hz": rate}
            if info.msgtype == POINTCLOUD2 and info.msgcount:
                entry["cloud"] = _summarise_cloud(reader, label, name, clouds, rate)
            topics.append(entry)
        readable, broke_off = _readable_counts(reader, label)
        out["damaged"] = [] if broke_off is None else [broke_off]
        for entry in topics:
            entry["readable"] = readable.get(entry["topic"], 0)
            if entry["readable"] != entry["messages"]:
                out["damaged"].append(f"topic {entry['topic']}: its index lists {entry['messages']} messages, "
                                      f"{entry['readable']} could be read (truncated or corrupt?)")
        out["topics"] = topics
    return out


def _readable_counts(reader, label: str) -> tuple[dict[str, int], str | None]:
    """Messages per topic that can be read (raw, not decoded), and where reading broke off, if it did."""
    counts: dict[str, int] = {}
    messages = reader.messages()
    k = 0
    while True:
        try:
            connection, _, _ = next(messages)
        except StopIteration:
            return counts, None
        except reader_errors() as e:
            return counts, f"{label}: reading stopped after {k} messages: {failure_reason(e)}"
        counts[connection.topic] = counts.get(connection.topic, 0) + 1
        k += 1


def _storage_of(reader) -> str:
    # a ROS 2 directory reader holds one storage reader per file
    storages = getattr(reader.storage, "storages", None) or [reader.storage]
    kind = type(storages[0]).__name__.lower()
    return "mcap" if "mcap" in kind else "sqlite3" if "sqlite" in kind else kind


def _summarise_cloud(reader, label, topic, clouds, rate) -> dict:
    decoded, fields, first = [], None, None
    for k, _, msg in read_messages(reader, topic, label):
        if first is None:
            first = msg
            fields = [{"name": f.name, "offset": int(f.offset), "datatype": _FIELD_TYPE_NAMES.get(f.datatype, str(f.datatype)),
                       "count": int(f.count)} for f in msg.fields]
        try:
            decoded.append(decode_cloud(msg, f"{label}: topic {topic}, message {k}"))
        except BagFormatError as e:
            return {"fields": fields, "height": int(msg.height), "width": int(msg.width), "error": str(e)}
        if len(decoded) >= clouds:
            break
    c0 = decoded[0]
    summary = {
        "frame_id": c0.frame_id, "fields": fields, "height": c0.height, "width": c0.width,
        "organised": c0.height > 1, "point_step": int(first.point_step), "is_bigendian": bool(first.is_bigendian),
        "points_per_message": [len(c.points) for c in decoded],
        "time_field": c0.time_field, "ring_field": c0.ring_field, "intensity_field": c0.intensity_field,
    }
    if c0.time_field is not None:
        sweep = 1.0 / rate if rate else 1.0 / DEFAULT_RATE_HZ
        try:
            ranges, description = [], ""
            for c in decoded:
                t, description = point_times_seconds(c.time_raw, c.stamp_ns, sweep, field=c.time_field)
                ranges.append((float(t.min()), float(t.max())) if len(t) else (0.0, 0.0))
            summary["time"] = description
            summary["time_range_s"] = [min(r[0] for r in ranges), max(r[1] for r in ranges)]
        except ScanLayoutError as e:
            summary["time"] = f"unreadable: {e}"
    if c0.ring is not None:
        rings = np.unique(np.concatenate([c.ring for c in decoded]))
        summary["rings"] = int(len(rings))
        summary["ring_range"] = [int(rings.min()), int(rings.max())] if len(rings) else None
    return summary
