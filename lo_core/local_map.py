"""A local map: the last few registered scans' features in one frame, as one registration target.

Each of the target's arrays grows at its back and lets go of the oldest scan at its front, so that
adding a scan copies that scan's features only. Concatenating all ten scans of a 10-scan map again
for every scan cost about 4% of a 32-beam scan's time. A target handed out stays valid after later
scans are added: its arrays are views of a region that is never written again.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from lo_core.matching import FeatureCloud


class _Column:
    """One growing array: rows appended at the back, dropped at the front."""

    def __init__(self) -> None:
        self.data: np.ndarray | None = None
        self.start = self.end = 0

    def push(self, rows: np.ndarray) -> None:
        if self.data is None:
            self.data = np.empty((0, *rows.shape[1:]), dtype=rows.dtype)
        n = len(rows)
        if self.end + n > len(self.data):  # into a new buffer, twice what is live: amortised O(1) a row
            live = self.data[self.start:self.end]
            grown = np.empty((max(2 * (len(live) + n), 64), *rows.shape[1:]), dtype=self.data.dtype)
            grown[:len(live)] = live
            self.data, self.start, self.end = grown, 0, len(live)
        self.data[self.end:self.end + n] = rows
        self.end += n

    def drop(self, n: int) -> None:
        self.start += n

    def view(self) -> np.ndarray:
        return self.data[self.start:self.end]


class LocalMap:
    """The features of the last ``size`` scans added (each already moved into the map's frame), oldest
    first, as one :class:`FeatureCloud`. Each scan's scan lines are new lines: a plane across two
    scans' lines spans two lines."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._columns: dict[tuple, _Column] = {}
        self._lengths: deque[dict[tuple, int]] = deque()  # per scan: its rows in each column
        self._next_line = 0
        self._voxel: dict[str, float] = {}
        self._wide_voxel: dict[str, float] = {}

    def __len__(self) -> int:
        return len(self._lengths)

    def clear(self) -> None:
        self._columns, self._lengths, self._next_line = {}, deque(), 0

    def add(self, cloud: FeatureCloud) -> None:
        """Add a scan's features, letting go of the oldest scan's if the map is full."""
        if len(self._lengths) == self.size:
            for key, n in self._lengths.popleft().items():
                self._columns[key].drop(n)
        top_line = max((int(r.max()) for r in cloud.raw_rows.values() if len(r)), default=0)
        arrays = {("raw_normals",): cloud.raw_normals}
        for kind in cloud.points:
            arrays[("points", kind)] = cloud.points[kind]
            arrays[("vectors", kind)] = cloud.vectors[kind]
            arrays[("anchors", kind)] = cloud.anchors[kind]
            arrays[("raw", kind)] = cloud.raw[kind]
            arrays[("raw_rows", kind)] = cloud.raw_rows[kind] + self._next_line
        for key, rows in arrays.items():
            self._columns.setdefault(key, _Column()).push(rows)
        self._lengths.append({key: len(rows) for key, rows in arrays.items()})
        self._next_line += 1 + top_line
        self._voxel, self._wide_voxel = cloud.voxel, cloud.wide_voxel

    def target(self) -> FeatureCloud:
        """The map's scans as one target (its voxel indexes built when first searched)."""
        def kinds(field: str) -> dict[str, np.ndarray]:
            return {key[1]: column.view() for key, column in self._columns.items() if key[0] == field}

        return FeatureCloud(
            points=kinds("points"), vectors=kinds("vectors"), anchors=kinds("anchors"), raw=kinds("raw"),
            raw_normals=self._columns[("raw_normals",)].view(), raw_rows=kinds("raw_rows"),
            voxel=dict(self._voxel), wide_voxel=dict(self._wide_voxel),
        )


def merged_clouds(clouds: list[FeatureCloud]) -> FeatureCloud:
    """Several scans' features, already in one frame, as one target."""
    local_map = LocalMap(len(clouds))
    for cloud in clouds:
        local_map.add(cloud)
    return local_map.target()
