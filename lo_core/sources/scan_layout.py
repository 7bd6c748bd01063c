"""Turning a driver's raw point arrays into a :class:`~lo_core.types.Scan`.

Bags and folders of scans carry points with whatever a driver chose to store:
per-point times in ns, us or s, relative to the message stamp or absolute;
ring numbers counted from the top or the bottom beam, or none; no column at
all. These helpers put that into lo-bench's layout (stamp = start of sweep,
``t`` seconds since it, row 0 = highest beam, row-major order) and fill what
is missing from geometry:

* rings from elevation angles (:func:`recover_rings`),
* columns and times from azimuth (:func:`azimuth_times`), with the
  simulator's convention: the head spins clockwise seen from above and the
  sweep starts at azimuth 0 (+x).

:func:`assemble_scan` does all of it and says, in its notes, what it derived.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lo_core.types import NS_PER_S, LidarParams, Scan

#: Point-time units tried, largest first (see :func:`point_times_seconds`).
TIME_UNITS: tuple[tuple[str, int], ...] = (("s", NS_PER_S), ("ms", 1_000_000), ("us", 1_000), ("ns", 1))
#: Point times may stray this many sweeps either side of the stamp, and span this many sweeps.
SWEEP_TOLERANCE = 1.5
#: More points than this cannot all fire at one instant (a column has at most 128 beams, x2 returns)...
MAX_POINTS_AT_ONE_INSTANT = 512
#: ...nor within this fraction of a sweep (3.6 degrees of azimuth).
MIN_SPAN_FRACTION = 0.01
#: Elevation histogram resolution used to find the gaps between beams.
ELEVATION_BINS = 1 << 16
#: gaps in sorted elevation this many times wider than the next narrower one separate beams
BEAM_GAP_RATIO = 4.0
#: gaps narrower than this (in elevation sine, ~0.0006 degrees) are rounding, not structure
BEAM_GAP_FLOOR = 1e-5
#: beams are counted from points at least this far (horizontally): near points smear the elevations
BEAM_COUNT_MIN_RANGE = 1.0
#: A gap between beams is at least this fraction of the median gap (Hesai's and Velodyne's
#: densest beams are 0.125-0.33 deg apart where the median spacing is about the same).
MIN_GAP_RATIO = 0.25
#: The gaps between beams are found among points at least this far away (metres): what
#: is left of the smear of near points' elevations after the beam-origin fit is largest there.
RING_FIT_MIN_RANGE = 1.0
#: Beam-origin fit (see :func:`recover_rings`): at most this many rounds, done when a
#: round moves the origin less than the tolerance; an offset beyond the maximum is no beam origin.
MAX_ORIGIN_FITS = 10
ORIGIN_TOLERANCE = 2e-4  # metres
MAX_ORIGIN_OFFSET = 0.3  # metres
ORIGIN_FIT_STRIDE = 4
#: Ring labels are taken as counted from the top (or the bottom) when this share of
#: neighbouring labels' mean elevations step down (or up); otherwise ranked by elevation.
LABEL_ORDER_AGREEMENT = 0.9


#: per-point field names the drivers use, in order of preference; matched ignoring case
TIME_FIELDS = ("t", "time", "timestamp", "time_offset", "timeoffset", "offset_time", "stamp")
RING_FIELDS = ("ring", "channel", "row", "line")
INTENSITY_FIELDS = ("intensity", "reflectivity", "reflectance", "signal", "scalar_intensity")


def find_field(names, candidates: tuple[str, ...]) -> str | None:
    """The first of ``candidates`` among ``names``, ignoring case, spelled as in ``names``."""
    lower = {n.lower(): n for n in names}
    return next((lower[c] for c in candidates if c in lower), None)


class ScanLayoutError(ValueError):
    """Raw point arrays that cannot be a sweep (message names the field at fault)."""


# ------------------------------------------------------------------ point times


def point_times_seconds(raw: np.ndarray, stamp_ns: int, sweep_s: float, field: str = "t") -> tuple[np.ndarray, str]:
    """Per-point times as float64 seconds since ``stamp_ns``, from a raw time field.

    The unit and convention are detected from the values against the sweep
    period ``sweep_s``. For each unit, largest first (s, ms, us, ns), the
    values are read two ways: *relative* (offset = value) and *absolute*
    (offset = value - stamp, on the stamp's clock, e.g. epoch). A reading fits
    when

    * its offsets span at most ``SWEEP_TOLERANCE`` (1.5) sweeps, and, for more
      than ``MAX_POINTS_AT_ONE_INSTANT`` points, at least ``MIN_SPAN_FRACTION``
      (1%) of a sweep: that many points cannot fire at one instant, and
    * every offset lies within 1.5 sweeps of the stamp (drivers that stamp
      the end of the sweep give offsets in [-sweep, 0]).

    The first unit with a fitting reading wins. Units are 1000x apart, so a
    sweep's times read in a larger unit span ~1000 sweeps and read in a
    smaller one span ~0.1% of a sweep: neither fits. When both readings fit
    (a stamp within a few sweeps of its clock's zero) the one whose offsets
    stay closer to the stamp wins.

    Returns ``(t, description)``, description like ``"field 't': uint32 ns
    relative to the scan stamp"``. Raises :class:`ScanLayoutError` naming the
    field when the values cannot be one sweep's times: not numeric, NaN or
    infinite, spanning far longer than a sweep, (almost) all equal (a field
    the driver left at zero), on another clock than the stamp, or absolute
    times in a float type too coarse to tell a sweep's points apart.
    """
    raw = np.asarray(raw)
    label = f"field {field!r}"
    if raw.dtype.kind not in "uif":
        raise ScanLayoutError(f"{label}: dtype {raw.dtype} is not a number")
    raw = raw.reshape(-1)
    if raw.size == 0:
        return np.zeros(0), f"{label}: empty"
    if raw.dtype.kind == "f":
        bad = int(np.count_nonzero(~np.isfinite(raw)))
        if bad:
            raise ScanLayoutError(f"{label}: {bad} of {raw.size} values are NaN or infinite")
    lo, hi = raw.min(), raw.max()
    stamp_ns = int(stamp_ns)
    window = SWEEP_TOLERANCE * sweep_s
    shortest = MIN_SPAN_FRACTION * sweep_s if raw.size > MAX_POINTS_AT_ONE_INSTANT else 0.0
    extremes = np.array([lo, hi], dtype=raw.dtype)
    nearest = None  # (distance from the stamp in s, unit) of a reading that only missed the stamp
    for unit, unit_ns in TIME_UNITS:
        span = (float(hi) - float(lo)) * unit_ns / NS_PER_S
        if span > window:
            continue
        fits = []
        for absolute in (False, True):
            reach = float(np.abs(_offset_seconds(extremes, unit_ns, stamp_ns if absolute else 0)).max())
            if absolute and raw.dtype.kind == "f":
                # before the span and reach tests: a float32 epoch collapses a sweep to one rounded value
                resolution = float(np.spacing(np.abs(extremes).max())) * unit_ns / NS_PER_S
                if resolution > 1e-3 * sweep_s and reach <= window + resolution:
                    raise ScanLayoutError(
                        f"{label}: {raw.dtype} holds absolute times in {unit} only to {resolution:.3g} s, "
                        f"too coarse to time points within a {sweep_s:.3g} s sweep"
                    )
            if span < shortest:
                continue
            if reach <= window:
                fits.append((reach, absolute))
            elif nearest is None or reach < nearest[0]:
                nearest = (reach, unit)
        if not fits:
            continue
        absolute = min(fits)[1]
        convention = "absolute (same clock as the scan stamp)" if absolute else "relative to the scan stamp"
        return _offset_seconds(raw, unit_ns, stamp_ns if absolute else 0), f"{label}: {raw.dtype} {unit} {convention}"
    values = f"{label}: values {lo}..{hi} ({raw.dtype})"
    if nearest is not None:
        raise ScanLayoutError(
            f"{values} span a sweep read as {nearest[1]} but lie {nearest[0]:.6g} s from the scan stamp: "
            f"neither relative to it nor on its clock"
        )
    as_ns = (float(hi) - float(lo)) / NS_PER_S
    if as_ns > window:
        raise ScanLayoutError(
            f"{values} span at least {as_ns:.6g} s (read as ns), far longer than a {sweep_s:.3g} s sweep"
        )
    raise ScanLayoutError(
        f"{values} for {raw.size} points span under {MIN_SPAN_FRACTION:.0%} of a sweep in every unit: "
        f"the field carries no per-point time"
    )


def _offset_seconds(values: np.ndarray, unit_ns: int, origin_ns: int) -> np.ndarray:
    """``values`` (in units of ``unit_ns``) minus ``origin_ns``, in float64 seconds.

    Integers are subtracted exactly before converting: epoch nanoseconds do not
    fit a float64 to better than ~256 ns.
    """
    whole, rest = divmod(origin_ns, unit_ns)
    if values.dtype.kind in "ui":
        ticks = values.astype(np.int64) - np.int64(whole)
        return (ticks.astype(np.float64) * unit_ns - rest) / NS_PER_S
    return ((values.astype(np.float64) - float(whole)) * unit_ns - rest) / NS_PER_S


# ------------------------------------------------------------------ rings


@njit(cache=True)
def elevation_sines(points, origin_z, origin_radius):
    """Sine of each point's elevation angle seen from a beam origin ``origin_z``
    above the sensor origin and ``origin_radius`` out from the axis towards the
    point (the sine is monotonic in the angle and cheaper than arctan2), and the
    point's distance from that origin."""
    n = points.shape[0]
    sine = np.empty(n)
    distance = np.empty(n)
    for i in range(n):
        horizontal = np.sqrt(points[i, 0] ** 2 + points[i, 1] ** 2) - origin_radius
        up = points[i, 2] - origin_z
        d = np.sqrt(horizontal * horizontal + up * up)
        distance[i] = d
        sine[i] = up / d if d > 0.0 else 0.0
    return sine, distance


@njit(cache=True)
def elevation_histogram(sine, use, lo, hi, bins):
    """Counts of the used points' elevation sines in ``bins`` equal bins over [lo, hi]."""
    counts = np.zeros(bins, dtype=np.int64)
    scale = (bins - 1) / (hi - lo)
    for i in range(sine.shape[0]):
        if use[i]:
            counts[int((sine[i] - lo) * scale)] += 1
    return counts


@njit(cache=True)
def beam_lookup(counts, rows, min_gap_ratio):
    """Ring of every histogram bin, 0 = highest beam.

    The ``rows - 1`` widest runs of empty bins (equal widths: lower bins first)
    are the gaps between beams, less those narrower than ``min_gap_ratio``
    times their median width: beams are tight, so such a run lies inside one
    beam, and choosing it would split a beam to make up for an empty one. Each
    gap's middle is a boundary. Beams with few points are kept (one point
    makes a bin) and spacing may otherwise be anything (Hesai and Ouster tables
    are not uniform). With fewer gaps than ``rows - 1``, the beams present are
    numbered 0.. from the top.
    """
    bins = counts.shape[0]
    occupied = np.flatnonzero(counts)
    lut = np.zeros(bins, dtype=np.int32)
    if occupied.shape[0] < 2 or rows < 2:
        return lut
    gaps = occupied[1:] - occupied[:-1] - 1
    wanted = min(rows - 1, gaps.shape[0])
    # the wanted-th widest width by selection, not a full sort: a smeared cloud
    # occupies a bin per point, so there are as many gaps as points
    cutoff = np.partition(gaps, gaps.shape[0] - wanted)[gaps.shape[0] - wanted]
    wider = 0
    for g in range(gaps.shape[0]):
        if gaps[g] > cutoff:
            wider += 1
    ties = wanted - wider
    chosen = np.empty(wanted, dtype=np.int64)
    k = 0
    for g in range(gaps.shape[0]):
        if gaps[g] > cutoff or (gaps[g] == cutoff and ties > 0):
            if gaps[g] == cutoff:
                ties -= 1
            chosen[k] = g
            k += 1
    median = np.median(gaps[chosen].astype(np.float64))
    chosen = chosen[gaps[chosen] >= min_gap_ratio * median]
    found = chosen.shape[0]
    ring = found  # the bottom bins belong to the lowest beam found
    b = 0
    for k in range(found + 1):
        # a bin whose centre lies below the middle of the gap, b + 1/2 < (first + last + 1) / 2, is below it
        stop = bins if k == found else (occupied[chosen[k]] + occupied[chosen[k] + 1] + 1) // 2
        while b < stop:
            lut[b] = ring
            b += 1
        ring -= 1
    return lut


@njit(cache=True)
def rings_from_lookup(sine, lo, hi, lut):
    """Ring of each point from the bin its elevation sine falls in."""
    n = sine.shape[0]
    bins = lut.shape[0]
    scale = (bins - 1) / (hi - lo)
    ring = np.empty(n, dtype=np.int32)
    for i in range(n):
        ring[i] = lut[min(max(int((sine[i] - lo) * scale), 0), bins - 1)]
    return ring


@njit(cache=True)
def beam_origin_step(sine, distance, ring, use, beams, stride):
    """Least-squares correction (dz, dr) of the beam origin, from every
    ``stride``-th used point (two parameters need no more than a fraction of a scan).

    A beam with elevation e fired from dz above and dr out from the assumed
    origin is seen, at distance d, at elevation e + (dz cos e - dr sin e) / d
    to first order, so its sine moves by cos e times that. Each beam's own mean
    sine and mean 1/d are removed, leaving a 2-parameter linear fit shared by
    all beams. (0, 0) when the distances do not vary enough to tell.
    """
    count = np.zeros(beams)
    mean_s = np.zeros(beams)
    mean_w = np.zeros(beams)
    for i in range(0, sine.shape[0], stride):
        if use[i]:
            k = ring[i]
            count[k] += 1.0
            mean_s[k] += sine[i]
            mean_w[k] += 1.0 / distance[i]
    cos_e = np.zeros(beams)
    for k in range(beams):
        if count[k] > 0:
            mean_s[k] /= count[k]
            mean_w[k] /= count[k]
            cos_e[k] = np.sqrt(max(0.0, 1.0 - mean_s[k] ** 2))
    a00 = a01 = a11 = b0 = b1 = 0.0
    spread = scale = 0.0
    for i in range(0, sine.shape[0], stride):
        if use[i]:
            k = ring[i]
            dw = 1.0 / distance[i] - mean_w[k]
            spread += dw * dw
            scale += mean_w[k] * mean_w[k]
            u = cos_e[k] * cos_e[k] * dw
            v = -cos_e[k] * mean_s[k] * dw
            y = sine[i] - mean_s[k]
            a00 += u * u
            a01 += u * v
            a11 += v * v
            b0 += u * y
            b1 += v * y
    det = a00 * a11 - a01 * a01
    if not (spread > 1e-9 * scale and det > 1e-9 * (a00 * a11)):
        return 0.0, 0.0
    return (a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det


def _rings_of(sine, use, rows):
    """Rings by :func:`beam_lookup` on the ``use`` points, and how many beams it found."""
    lo, hi = float(sine.min()), float(sine.max())
    if not lo < hi:
        return np.zeros(len(sine), dtype=np.int32), 1
    lut = beam_lookup(elevation_histogram(sine, use, lo, hi, ELEVATION_BINS), rows, MIN_GAP_RATIO)
    return rings_from_lookup(sine, lo, hi, lut), int(lut[0]) + 1


def recover_rings(points: np.ndarray, rows: int) -> np.ndarray:
    """Ring (row) index of every point, 0 = highest beam, from elevation angles.

    A 1-D clustering of the elevations into ``rows`` beams by gaps: a fine
    histogram (``ELEVATION_BINS`` bins) of elevation sines, whose ``rows - 1``
    widest empty runs separate the beams (:func:`beam_lookup`). Exact whenever
    each beam's elevations are tighter than the gaps between beams, whatever
    the beam table, and a beam with a single point still counts.

    Real beams fire from origins off the frame's origin (Ouster: 15.8 mm out
    from the axis, and in Ouster's ``os_sensor`` frame another 36 mm up),
    which smears the elevations of near points across neighbouring beams. So the
    beams are first found among far points (beyond the mean distance), the
    offset of the beam origin is fitted to how each beam's elevation drifts
    with 1/distance (:func:`beam_origin_step`), and the fit is repeated with
    ever nearer points (the distance threshold halves) on elevations seen from
    the corrected origin. Without an offset (simulated scans) the first fit
    finds none and this costs one pass.

    Finally every point at least ``RING_FIT_MIN_RANGE`` away takes part in the
    gaps (all points, when those show fewer beams). If fewer than ``rows`` beams
    have points (sky), the beams present are numbered 0.. from the top, and no
    beam is split to make up the count (gaps under ``MIN_GAP_RATIO`` of the
    median are not gaps between beams). int32.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int32)
    origin_z = origin_radius = 0.0
    sine, distance = elevation_sines(points, origin_z, origin_radius)
    threshold = max(RING_FIT_MIN_RANGE, float(distance.mean()))
    for _ in range(MAX_ORIGIN_FITS):
        fit = distance >= threshold
        ring, beams = _rings_of(sine, fit, rows)
        dz, dr = beam_origin_step(sine, distance, ring, fit, beams, ORIGIN_FIT_STRIDE)
        if max(abs(dz), abs(dr)) < ORIGIN_TOLERANCE:
            if beams == rows and origin_z == origin_radius == 0.0:
                return ring  # no offset and every beam among far points: near ones cannot change that
            if threshold == RING_FIT_MIN_RANGE or origin_z == origin_radius == 0.0:
                break
            # settled among far points: near points are already well corrected, check them all at once
            threshold = RING_FIT_MIN_RANGE
            continue
        origin_z, origin_radius = origin_z + dz, origin_radius + dr
        threshold = max(RING_FIT_MIN_RANGE, threshold / 2)
        sine, distance = elevation_sines(points, origin_z, origin_radius)
    if max(abs(origin_z), abs(origin_radius)) > MAX_ORIGIN_OFFSET:  # not a beam origin: the fit failed
        origin_z = origin_radius = 0.0
        sine, distance = elevation_sines(points, origin_z, origin_radius)
    far = distance >= RING_FIT_MIN_RANGE
    ring, beams = _rings_of(sine, far, rows)
    if beams < rows and not far.all():
        everything, more = _rings_of(sine, np.ones_like(far), rows)
        if more > beams:
            ring = everything
    return ring


def count_beams(points: np.ndarray) -> int:
    """How many beams (rings) a sweep's elevations show: 1 + the number of wide gaps.

    Elevation sines of points beyond ``BEAM_COUNT_MIN_RANGE`` are sorted; the
    gaps between beams are far wider than any gap inside a beam, so the beam
    count is where the sorted gap widths drop the most (by at least
    ``BEAM_GAP_RATIO``; gaps under ``BEAM_GAP_FLOOR`` count as that floor, so
    float rounding inside a beam makes no drop). 0 when there is no such
    drop (no rings: e.g. Livox). Beams without returns in this sweep are not
    counted.
    """
    points = np.asarray(points, dtype=np.float64)
    horizontal = np.hypot(points[:, 0], points[:, 1])
    far = horizontal >= BEAM_COUNT_MIN_RANGE
    if far.sum() < 2:
        far = horizontal > 0
    sine = np.sort(points[far, 2] / np.linalg.norm(points[far], axis=1))
    gaps = np.sort(np.diff(sine))[::-1]
    gaps = gaps[: 1024 + 1]  # no sensor has more beams
    if len(gaps) < 2 or gaps[0] <= 0:
        return 1 if len(sine) else 0
    drops = gaps[:-1] / np.maximum(gaps[1:], BEAM_GAP_FLOOR)
    k = int(np.argmax(drops))
    return k + 2 if drops[k] >= BEAM_GAP_RATIO else 0


def count_columns(points: np.ndarray, row: np.ndarray) -> int:
    """Columns of the sweep from the azimuth step between neighbouring points of a ring
    (robust to missing returns, unlike the number of points per ring)."""
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    steps = []
    for r in np.unique(row):
        a = np.sort(azimuth[row == r])
        d = np.diff(a)
        steps.append(d[d > 1e-9])
    steps = np.concatenate(steps) if steps else np.zeros(0)
    if len(steps) == 0:
        return max(1, int(np.bincount(row).max()) if len(row) else 1)
    return max(1, int(round(2 * np.pi / float(np.median(steps)))))


# ------------------------------------------------------------------ azimuth


def azimuth_times(points: np.ndarray, sweep_s: float, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """(t seconds since sweep start, col int32) from each point's azimuth.

    The simulator's convention: column c has azimuth -2*pi*c/columns (the head
    spins clockwise seen from above, column 0 at azimuth 0 = +x), a point
    takes the nearest column, and ``t = col * sweep_s / columns``.
    """
    points = np.asarray(points, dtype=np.float64)
    # numpy's arctan2 is vectorised, several times faster than a compiled loop's
    turns = np.arctan2(points[:, 1], points[:, 0]) * (-columns / (2.0 * np.pi))
    col = np.rint(turns).astype(np.int32) % np.int32(columns)
    return col * (sweep_s / columns), col


# ------------------------------------------------------------------ assembly


@njit(cache=True)
def valid_returns(points):
    """Points with finite coordinates, not all zero (organised clouds store a
    missing return as (0, 0, 0) or NaN)."""
    n = points.shape[0]
    keep = np.empty(n, dtype=np.bool_)
    for i in range(n):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        keep[i] = np.isfinite(x) and np.isfinite(y) and np.isfinite(z) and (x != 0.0 or y != 0.0 or z != 0.0)
    return keep


@njit(cache=True)
def row_major_order(row, col, t, rows, columns):
    """Permutation sorting points by (row, col, t), stable: a counting sort on
    the cell, then insertion sort by time inside each cell (a cell holds one
    point, two or three with multiple returns)."""
    n = row.shape[0]
    cells = rows * columns
    start = np.zeros(cells + 1, dtype=np.int64)
    for i in range(n):
        start[row[i] * columns + col[i] + 1] += 1
    for c in range(cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        cell = row[i] * columns + col[i]
        order[fill[cell]] = i
        fill[cell] += 1
    for c in range(cells):
        for j in range(start[c] + 1, start[c + 1]):
            item = order[j]
            k = j - 1
            while k >= start[c] and t[order[k]] > t[item]:
                order[k + 1] = order[k]
                k -= 1
            order[k + 1] = item
    return order


def assemble_scan(
    stamp_ns: int,
    points: np.ndarray,
    lidar: LidarParams,
    *,
    t: np.ndarray | None = None,
    ring: np.ndarray | None = None,
    col: np.ndarray | None = None,
    intensity: np.ndarray | None = None,
    stamp_at: str = "start",
) -> tuple[Scan, dict[str, str]]:
    """A :class:`Scan` from raw per-point arrays, with notes on what was derived.

    * Points with a non-finite coordinate or at exactly (0, 0, 0) (how drivers
      store missing returns in organised clouds) are dropped.
    * ``ring`` None: recovered from elevation angles (:func:`recover_rings`).
      A given ring is put in row order, 0 = highest beam: labels counted from
      the bottom (Velodyne) are flipped, and labels that do not follow
      elevation at all (laser ids) are ranked by their mean elevation.
    * ``col`` None: from azimuth (:func:`azimuth_times`).
    * ``t`` None: from the column, ``t = col * sweep / columns``.
    * ``stamp_at="end"``: ``stamp_ns`` marks the end of the sweep. The stamp
      moves back one nominal sweep (``1 / rate_hz``) to the start; given times
      (seconds since the given stamp, so mostly in [-sweep, 0]) move forward
      by the same amount and so stay >= 0 up to a sweep that ran long; derived
      times already count from the sweep start and are not shifted.
      ``stamp_at="auto"``: "end" when the given times mostly precede the stamp
      (median below -sweep/4), else "start". With ``stamp_at="start"``, such
      times raise :class:`ScanLayoutError` rather than give a scan whose points
      fired before its stamp.
    * Sorted row-major: row, then column, then time.

    Notes have one entry per derived thing, e.g. ``{"ring": "recovered from
    elevation angles (64 beams)", "point_time": "from azimuth"}``.
    """
    if stamp_at not in ("start", "end", "auto"):
        raise ScanLayoutError(f"stamp_at: must be 'start', 'end' or 'auto', got {stamp_at!r}")
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ScanLayoutError(f"points: must be (N, 3), got shape {points.shape}")
    n = points.shape[0]
    given = {"t": t, "ring": ring, "col": col, "intensity": intensity}
    for name, values in given.items():
        if values is not None and np.shape(values) != (n,):
            raise ScanLayoutError(f"{name}: shape {np.shape(values)} for {n} points")
    points = np.ascontiguousarray(points, dtype=np.float64)
    keep = valid_returns(points)
    if t is not None:
        t = np.asarray(t, dtype=np.float64)
        if not np.isfinite(t).all():
            bad = ~np.isfinite(t[keep])
            if bad.any():
                raise ScanLayoutError(f"t: {int(bad.sum())} of {int(keep.sum())} valid points have a non-finite time")
    if not keep.all():
        points = points[keep]
        given = {name: None if v is None else np.asarray(v)[keep] for name, v in given.items()}
    t, ring, col, intensity = (given[name] for name in ("t", "ring", "col", "intensity"))
    points = np.ascontiguousarray(points)
    notes: dict[str, str] = {}

    if ring is None:
        row = recover_rings(points, lidar.rows)
        notes["ring"] = f"recovered from elevation angles ({lidar.rows} beams)"
    else:
        row, how = _rows_from_ring_labels(np.asarray(ring), points, lidar.rows)
        if how:
            notes["ring"] = how

    if col is None:
        _, col = azimuth_times(points, lidar.sweep_seconds, lidar.columns)
        notes["col"] = "from azimuth"
        time_source = "from azimuth"
    else:
        col = _checked_labels(np.asarray(col), lidar.columns, "col", "columns")
        time_source = "from column index"

    sweep_s = lidar.sweep_seconds
    sweep_ns = int(round(sweep_s * NS_PER_S))
    stamp_ns = int(stamp_ns)
    before_stamp = t is not None and len(t) > 0 and float(np.median(t)) < -0.25 * sweep_s
    if stamp_at == "auto":
        stamp_at = "end" if before_stamp else "start"
    elif stamp_at == "start" and before_stamp:
        raise ScanLayoutError(
            f"t: point times run from {t.min():.6g} to {t.max():.6g} s, mostly before the stamp: "
            f"it marks the end of the sweep (stamp_at='end' or 'auto')"
        )
    if stamp_at == "end":
        stamp_ns -= sweep_ns
        notes["stamp"] = "moved from the end of the sweep to its start (one sweep earlier)"
    if t is None:
        t = col * (sweep_s / lidar.columns)  # counts from the sweep start whatever the stamp marked
        notes["point_time"] = time_source
    elif stamp_at == "end":
        t = t + sweep_ns / NS_PER_S

    if intensity is None:
        intensity = np.zeros(len(points), dtype=np.float32)
        notes["intensity"] = "missing: zeros"

    order = row_major_order(row, col, t, lidar.rows, lidar.columns)
    scan = Scan(
        stamp_ns=stamp_ns,
        points=np.take(points, order, axis=0),  # several times faster than points[order] on (N, 3)
        t=np.asarray(t, dtype=np.float64)[order],
        row=row[order],
        col=col[order],
        intensity=np.asarray(intensity, dtype=np.float32)[order],
    )
    return scan, notes


@njit(cache=True)
def ring_elevation_sums(points, ring, rows):
    """Per ring label: how many points carry it and the sum of their elevation sines."""
    counts = np.zeros(rows, dtype=np.int64)
    sums = np.zeros(rows)
    for i in range(points.shape[0]):
        d = np.sqrt(points[i, 0] ** 2 + points[i, 1] ** 2 + points[i, 2] ** 2)
        if d > 0.0:
            counts[ring[i]] += 1
            sums[ring[i]] += points[i, 2] / d
    return counts, sums


def _checked_labels(values: np.ndarray, count: int, name: str, what: str) -> np.ndarray:
    if values.dtype.kind not in "ui":
        if values.dtype.kind != "f" or not np.all(values == np.round(values)):
            raise ScanLayoutError(f"{name}: dtype {values.dtype} values are not whole numbers")
    if len(values) and (values.min() < 0 or values.max() >= count):
        raise ScanLayoutError(f"{name}: values {values.min()}..{values.max()} outside 0..{count - 1} ({count} {what})")
    return values.astype(np.int32)


def _rows_from_ring_labels(ring: np.ndarray, points: np.ndarray, rows: int) -> tuple[np.ndarray, str]:
    """Row of each point from a driver's ring labels, and a note if the labels were reordered."""
    ring = _checked_labels(ring, rows, "ring", "rows")
    if len(ring) == 0:
        return ring, ""
    counts, sine_sums = ring_elevation_sums(points, ring, rows)
    present = np.flatnonzero(counts)
    mean_sine = sine_sums[present] / counts[present]
    # near points smeared across beams may swap two neighbouring means: judge by the bulk
    steps = np.diff(mean_sine)
    if len(steps) == 0 or np.mean(steps < 0) >= LABEL_ORDER_AGREEMENT:
        return ring, ""
    if np.mean(steps > 0) >= LABEL_ORDER_AGREEMENT:
        return (rows - 1 - ring).astype(np.int32), "flipped: ring 0 is the lowest beam in the data"
    rank = np.zeros(rows, dtype=np.int32)
    rank[present[np.argsort(-mean_sine, kind="stable")]] = np.arange(len(present), dtype=np.int32)
    return rank[ring], "reordered by beam elevation: ring labels do not follow elevation (laser ids)"
