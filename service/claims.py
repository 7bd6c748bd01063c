"""The paper's conclusions as rules over ablation tables, each decided by a bootstrap interval.

A rule takes the table of one experiment (:func:`service.analysis.ablation`) and pairs its runs by
sequence: for every sequence, the percent change of one variant against another, ``100 (a - b) / b``
in the metric (an error: negative is better). Over the sequences it takes the median change and
its 95% percentile-bootstrap interval (:func:`service.analysis.bootstrap_median_interval`,
resampling sequences), and the sign count. Each claim is a list of conditions on intervals:

* "a beats b": the interval lies below 0 (true), above 0 (false), or straddles it (undecided);
* "similar" / "matters little": the interval lies within +-``SIMILAR_PP`` (true), entirely outside
  it (false), or overlaps its edge (undecided);
* "far more": the interval lies above ``FAR_PP`` (true), below it (false), or overlaps it.

Fewer than ``MIN_SEQUENCES`` paired sequences decide nothing. A run whose registration failed on more
than ``MAX_FAILED_SHARE`` of its scans is left out of every comparison: a failed scan keeps its initial
guess, which under ground-truth initialization is the ground-truth step, so failing reads as accuracy
(nearest-neighbour eigen curvature finds no planes on a VLP-16 and would score 0 error). A claim **held** when every condition
is true, **did not hold** when any is false, and is **inconclusive** otherwise. The rules are pure
functions of the tables, so they are tested on hand-made tables.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lo_core.metrics import percent_change
from service.analysis import BOOTSTRAP_SAMPLES, bootstrap_median_interval, percentile_interval
from service.palette import twin_spec

#: "similar" / "matters little": a median change within this many percentage points of 0
SIMILAR_PP = 10.0
#: "far more sensitive": a change larger by at least this many percentage points
FAR_PP = 50.0
#: fewer paired sequences than this decide nothing (a bootstrap of one or two values is no interval)
MIN_SEQUENCES = 3
CONFIDENCE = 0.95
#: runs that failed to register more than this share of their scans are left out (see above)
MAX_FAILED_SHARE = 0.01
VEHICLE, HANDHELD = "vehicle", "handheld"
UNSTRUCTURED_WORLDS = ("forest", "urban_road")
STRUCTURED_WORLDS = ("campus", "indoor")
HELD, NOT_HELD, INCONCLUSIVE = "held", "did not hold", "inconclusive"


# --------------------------------------------------------------------------- statistics


@dataclass(frozen=True)
class Interval:
    """A median (or a difference of two medians) with its bootstrap interval, and the per-sequence
    values behind it (what the sign count reads). No interval below ``MIN_SEQUENCES`` values."""

    estimate: float | None
    low: float | None = None
    high: float | None = None
    values: tuple[float, ...] = ()

    @property
    def decided(self) -> bool:
        return self.low is not None and self.high is not None

    def text(self, unit: str = "%") -> str:
        """``+12.3% [+5.1, +20.0] (21 sequences: 3 lower, 18 higher)``."""
        if self.estimate is None:
            return "n/a (no sequences)"
        out = f"{self.estimate:+.1f}{unit}" + (f" [{self.low:+.1f}, {self.high:+.1f}]" if self.decided else "")
        if self.values:
            n = len(self.values)
            out += (f" ({n} sequence{'s' if n != 1 else ''}: {sum(v < 0 for v in self.values)} lower, "
                    f"{sum(v > 0 for v in self.values)} higher)")
        return out


def _finite(values) -> np.ndarray:
    return np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)


def interval(values) -> Interval:
    """The median of ``values`` with its bootstrap interval (none below ``MIN_SEQUENCES`` values)."""
    x = _finite(values)
    if len(x) == 0:
        return Interval(None)
    if len(x) < MIN_SEQUENCES:
        return Interval(float(np.median(x)), values=tuple(x))
    low, high = bootstrap_median_interval(x, CONFIDENCE)
    return Interval(float(np.median(x)), low, high, tuple(x))


def difference_interval(a, b, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> Interval:
    """median(a) - median(b) for two groups of different sequences (not paired), with a percentile
    bootstrap interval resampling each group on its own."""
    a, b = _finite(a), _finite(b)
    if min(len(a), len(b)) == 0:
        return Interval(None)
    estimate = float(np.median(a) - np.median(b))
    if min(len(a), len(b)) < MIN_SEQUENCES:
        return Interval(estimate)
    rng = np.random.default_rng(seed)
    diff = (np.median(rng.choice(a, size=(samples, len(a))), axis=1)
            - np.median(rng.choice(b, size=(samples, len(b))), axis=1))
    return Interval(estimate, *percentile_interval(diff, CONFIDENCE))


def rank_correlation_interval(x, y, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> Interval:
    """Spearman's rank correlation of paired ``x`` and ``y`` (one pair per sequence), with a percentile
    bootstrap interval resampling the pairs. Resamples whose ranks are all tied on a side are dropped."""
    from scipy.stats import rankdata

    pairs = np.array([(a, b) for a, b in zip(x, y) if math.isfinite(a) and math.isfinite(b)], dtype=float)
    if len(pairs) < MIN_SEQUENCES:
        return Interval(None)

    def spearman(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # (B, n) -> (B,)
        ra, rb = rankdata(a, axis=-1), rankdata(b, axis=-1)
        ra, rb = ra - ra.mean(axis=-1, keepdims=True), rb - rb.mean(axis=-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (ra * rb).sum(axis=-1) / np.sqrt((ra * ra).sum(axis=-1) * (rb * rb).sum(axis=-1))

    estimate = float(spearman(pairs[:, 0], pairs[:, 1]))
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(pairs), size=(samples, len(pairs)))
    rho = spearman(pairs[picks, 0], pairs[picks, 1])
    rho = rho[np.isfinite(rho)]
    if not math.isfinite(estimate) or len(rho) == 0:
        return Interval(None)
    return Interval(estimate, *percentile_interval(rho, CONFIDENCE))


def below(iv: Interval, bound: float = 0.0) -> bool | None:
    """The estimate lies below ``bound``: True if the whole interval does, False if all of it lies above."""
    if not iv.decided:
        return None
    return True if iv.high < bound else False if iv.low > bound else None


def above(iv: Interval, bound: float = 0.0) -> bool | None:
    """The estimate lies above ``bound``: True if the whole interval does, False if all of it lies below."""
    if not iv.decided:
        return None
    return True if iv.low > bound else False if iv.high < bound else None


def inside(iv: Interval, band: float = SIMILAR_PP) -> bool | None:
    """The median lies within +-``band``: True if the whole interval does, False if none of it does."""
    if not iv.decided:
        return None
    if -band <= iv.low and iv.high <= band:
        return True
    if iv.high < -band or iv.low > band:
        return False
    return None


# --------------------------------------------------------------------------- reading tables


@dataclass(frozen=True)
class Condition:
    text: str
    holds: bool | None


@dataclass
class Finding:
    number: int
    claim: str
    rule: str
    measured: str
    conditions: list[Condition]
    details: dict[str, Any] = field(default_factory=dict)
    #: the spec in examples/paper/ it was judged on (its file stem), set by :func:`judge`
    experiment: str = ""
    #: what tells two findings of one claim apart (e.g. how the IMU was integrated)
    variant: str = ""

    @property
    def label(self) -> str:
        return f"{self.number}{f' ({self.variant})' if self.variant else ''}"

    @property
    def verdict(self) -> str:
        if any(c.holds is False for c in self.conditions):
            return NOT_HELD
        if self.conditions and all(c.holds for c in self.conditions):
            return HELD
        return INCONCLUSIVE


def pct(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:+.1f}%"


def matches(entry: dict, point: dict[str, str]) -> bool:
    return all(entry["point"].get(axis) == label for axis, label in point.items())


def counted(entry: dict) -> bool:
    """Whether a run's value takes part: it has one, and it failed on at most ``MAX_FAILED_SHARE`` of its scans."""
    if entry["value"] is None:
        return False
    failed, done = entry.get("failed_scans") or 0, entry.get("scans_done") or 0
    return failed <= MAX_FAILED_SHARE * done


def values(table: dict, point: dict[str, str]) -> dict[str, float]:
    """sequence -> metric value at ``point`` (axis -> label), of the runs that count."""
    return {e["sequence"]: e["value"] for e in table["entries"] if matches(e, point) and counted(e)}


def left_out(table: dict) -> list[str]:
    """``variant on sequence`` of every run left out for failing on too many scans."""
    return [f"{e['variant']} on {e['sequence']} ({e['failed_scans']} of {e['scans_done']} scans failed)"
            for e in table["entries"] if e["value"] is not None and not counted(e)]


def paired(table: dict, of: dict[str, str], against: dict[str, str],
           sequences: set[str] | None = None) -> dict[str, float]:
    """sequence -> percent change of the value at ``of`` against the value at ``against``."""
    a, b = values(table, of), values(table, against)
    return {s: percent_change(a[s], b[s]) for s in sorted(a.keys() & b.keys())
            if b[s] != 0 and (sequences is None or s in sequences)}


def differences(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """sequence -> a - b (percentage points), for the sequences in both."""
    return {s: a[s] - b[s] for s in sorted(a.keys() & b.keys())}


def labels(table: dict, axis: str) -> list[str]:
    return sorted({e["point"][axis] for e in table["entries"] if axis in e["point"]}, key=_as_number)


def _as_number(label: str) -> float:
    try:
        return float(label)
    except ValueError:
        return math.inf


def sequences_where(table: dict, predicate: Callable[[Any], bool]) -> set[str]:
    """Sequences whose simulated twin (or the twin of their dataset) satisfies ``predicate``."""
    out = set()
    for e in table["entries"]:
        spec = twin_spec(e["sequence"])
        if spec is not None and predicate(spec):
            out.add(e["sequence"])
    return out


# --------------------------------------------------------------------------- the rules


def claim_dewarp(table: dict) -> Finding:
    cv = interval(paired(table, {"dewarp.method": "constant_velocity"}, {"dewarp.method": "none"}).values())
    imu = interval(paired(table, {"dewarp.method": "imu"}, {"dewarp.method": "none"}).values())
    imu_cv = interval(paired(table, {"dewarp.method": "imu"}, {"dewarp.method": "constant_velocity"}).values())
    return Finding(
        1, "IMU dewarping beats constant-velocity dewarping, which beats none.",
        "paired per sequence: CV against none below 0, and IMU against CV below 0",
        f"CV vs none {cv.text()}; IMU vs CV {imu_cv.text()}; IMU vs none {imu.text()}",
        [Condition(f"CV dewarping beats none: {cv.text()}", below(cv)),
         Condition(f"IMU beats CV: {imu_cv.text()}", below(imu_cv))])


def claim_initialization(table: dict, imu: str = "imu", variant: str = "") -> Finding:
    """The guesses on their own (no optimization): CV against the IMU variant ``imu`` of axis ``guess``."""
    cv_vs_imu = paired(table, {"guess": "constant_velocity"}, {"guess": imu})
    vehicle = sequences_where(table, lambda s: s.motion.kind == VEHICLE)
    handheld = sequences_where(table, lambda s: s.motion.kind == HANDHELD)
    v = interval(x for s, x in cv_vs_imu.items() if s in vehicle)
    h = interval(x for s, x in cv_vs_imu.items() if s in handheld)
    return Finding(
        2, "Constant-velocity initialization is better for smooth vehicle motion, IMU initialization "
           "for aggressive handheld motion.",
        "error of the CV guess against the IMU guess (no optimization), paired per sequence: below 0 on the "
        "vehicle twins, above 0 on the handheld twins",
        f"CV vs IMU: vehicle twins {v.text()}; handheld twins {h.text()}",
        [Condition(f"CV better on vehicles: {v.text()}", below(v)),
         Condition(f"IMU better handheld: {h.text()}", above(h))],
        {"cv_vs_imu_percent": cv_vs_imu}, variant=variant)


def claim_curvature(table: dict) -> Finding:
    axis = "curvature"  # named variants: each method with its own planar threshold
    se = interval(paired(table, {axis: "scanline_eigen"}, {axis: "loam"}).values())
    nn = interval(paired(table, {axis: "nn_eigen"}, {axis: "loam"}).values())
    se_nn = interval(paired(table, {axis: "scanline_eigen"}, {axis: "nn_eigen"}).values())
    return Finding(
        3, "The three curvature methods give similar drift.",
        f"paired per sequence, each pair of methods within +-{SIMILAR_PP:g} percentage points",
        f"vs LOAM: scan-line eigen {se.text()}; nearest-neighbour eigen {nn.text()}",
        [Condition(f"scan-line eigen similar to LOAM: {se.text()}", inside(se)),
         Condition(f"nearest-neighbour eigen similar to LOAM: {nn.text()}", inside(nn)),
         Condition(f"the two eigen methods similar: {se_nn.text()}", inside(se_nn))])


#: the initializations the epsilon experiment compares with ground truth
OTHER_INITIALIZATIONS = ("identity", "constant_velocity", "imu")


def claim_epsilon(table: dict) -> Finding:
    eps, init = "registration.epsilon", "initialization.method"
    epsilons = labels(table, eps)
    zero = next((e for e in epsilons if _as_number(e) == 0.0), "0.0")
    one = next((e for e in epsilons if _as_number(e) == 1.0), "1.0")
    conditions, worse = [], {}
    for e in epsilons:
        if _as_number(e) > 0:
            worse[e] = iv = interval(paired(table, {eps: e, init: "ground_truth"}, {eps: zero, init: "ground_truth"})
                                     .values())
            conditions.append(Condition(f"epsilon {e} worse than 0 (ground-truth init): {iv.text()}", above(iv)))

    def sensitivity(e: str) -> dict[str, float]:
        """sequence -> the middle of the changes from ground-truth init to the three others, at ``e``."""
        per_init = [paired(table, {eps: e, init: m}, {eps: e, init: "ground_truth"}) for m in OTHER_INITIALIZATIONS]
        common = set.intersection(*(set(p) for p in per_init)) if per_init else set()
        return {s: float(np.median([p[s] for p in per_init])) for s in sorted(common)}

    sens = {e: sensitivity(e) for e in epsilons}
    for e in epsilons:
        if e != one:
            iv = interval(differences(sens.get(one, {}), sens[e]).values())
            conditions.append(Condition(
                f"epsilon 1 more sensitive to initialization than epsilon {e}: {iv.text(' pp')}", above(iv)))
    return Finding(
        4, "Any epsilon > 0 in pseudo-point-to-plane degrades accuracy; epsilon = 1 (point-to-point) is the "
           "most sensitive to initialization.",
        "every epsilon > 0 worse than epsilon 0 at ground-truth initialization (paired, above 0); a sequence's "
        "sensitivity at an epsilon is the middle of its changes from ground-truth initialization to identity, "
        "CV and IMU, and epsilon 1's exceeds every other epsilon's (paired difference above 0)",
        "vs epsilon 0: " + "; ".join(f"{e} {iv.text()}" for e, iv in worse.items())
        + ". Sensitivity (median over sequences): "
        + ", ".join(f"eps {e} {pct(interval(s.values()).estimate)}" for e, s in sens.items()),
        conditions, {"init_sensitivity_percent": {e: interval(s.values()).estimate for e, s in sens.items()}})


def claim_plane_to_plane(table: dict) -> Finding:
    axis = "registration.planar_residual"
    p2p = interval(paired(table, {axis: "plane_to_plane"}, {axis: "point_to_plane"}).values())
    return Finding(
        5, "Plane-to-plane beats point-to-plane.",
        "plane-to-plane against point-to-plane, paired per sequence, below 0",
        f"vs point-to-plane: {p2p.text()}",
        [Condition(f"plane-to-plane better: {p2p.text()}", below(p2p))])


def claim_point_features(table: dict) -> Finding:
    """The paper's Fig. 7: per feature set, the change from constant-velocity to identity initialization."""
    types, init = "features.types", "initialization.method"

    def sensitivity(feature: str) -> dict[str, float]:
        return paired(table, {types: feature, init: "identity"}, {types: feature, init: "constant_velocity"})

    point = sensitivity("point")
    conditions, measured = [], [f"point {interval(point.values()).text()}"]
    for other in ("planar", "planar_edge"):
        theirs = sensitivity(other)
        measured.append(f"{other} {interval(theirs.values()).text()}")
        gap = interval(differences(point, theirs).values())
        conditions.append(Condition(f"point's change exceeds {other}'s by more than {FAR_PP:g} points: "
                                    f"{gap.text(' pp')}", above(gap, FAR_PP)))
    return Finding(
        6, "Point features are far more sensitive to initialization than planar features.",
        f"per sequence, the change from CV to identity initialization; point features' exceeds planar and "
        f"planar + edge features' by more than {FAR_PP:g} percentage points (paired difference)",
        "CV -> identity: " + "; ".join(measured), conditions)


def claim_edges(table: dict) -> Finding:
    """The paper's grouping: the twins of the datasets it calls unstructured against the others."""
    unstructured = sequences_where(table, lambda s: s.world.kind in UNSTRUCTURED_WORLDS)
    structured = sequences_where(table, lambda s: s.world.kind in STRUCTURED_WORLDS)
    return _edges_finding(
        table, unstructured, structured, "",
        "the unstructured twins (forest, urban road)", "the structured twins' (campus, indoor)")


def claim_edges_measured(table: dict, along_track: dict[str, float]) -> Finding:
    """The same claim with structure measured (lo_core.structure): a sequence's planes hold its motion
    less (``along_track`` lower) below the median of the experiment's sequences than above it; and the
    rank correlation of that information with what edges change, reported beside."""
    types = "features.types"
    changes = paired(table, {types: "planar_edge"}, {types: "planar"})
    measured = {s: along_track[s] for s in changes if math.isfinite(along_track.get(s, math.nan))}
    middle = float(np.median(list(measured.values()))) if measured else math.nan
    finding = _edges_finding(
        table, {s for s, a in measured.items() if a < middle}, {s for s, a in measured.items() if a >= middle},
        "structure measured",
        f"the sequences whose planes hold the motion least (along-track information below the median, {middle:.3f})",
        "the others'")
    rho = rank_correlation_interval([measured[s] for s in measured], [changes[s] for s in measured])
    finding.measured += (f"; rank correlation of along-track information with the change {rho.text('')} "
                         "(positive: edges help more where planes hold the motion less)")
    finding.details["along_track"] = measured
    return finding


def _edges_finding(table: dict, lacking: set[str], holding: set[str], variant: str, lacking_text: str,
                   holding_text: str) -> Finding:
    types = "features.types"
    u_changes = paired(table, {types: "planar_edge"}, {types: "planar"}, lacking)
    s_changes = paired(table, {types: "planar_edge"}, {types: "planar"}, holding)
    u, s = interval(u_changes.values()), interval(s_changes.values())
    gap = difference_interval(u_changes.values(), s_changes.values())
    return Finding(
        7, "Edge features help in unstructured environments and matter little in structured ones.",
        f"planar + edge against planar (CV initialization), paired per sequence: below 0 on {lacking_text}, "
        f"below {holding_text} (difference of medians), and within +-{SIMILAR_PP:g} points there",
        f"planar + edge vs planar: unstructured {u.text()}; structured {s.text()}",
        [Condition(f"edges help unstructured: {u.text()}", below(u)),
         Condition(f"edges help more unstructured than structured: {gap.text(' pp')}", below(gap)),
         Condition(f"edges matter little structured: {s.text()}", inside(s))], variant=variant)


#: the initialization experiment's IMU variants: (grid label, what the finding says), the paper's first
IMU_VARIANTS = (("imu_reference", "IMU integrated as the reference does"), ("imu_exact", "IMU integrated exactly"))

#: (the spec in examples/paper/ a conclusion is judged on, its rules: (table, each sequence's along-track
#: planar information) -> findings; only the measured edges rule reads the second)
CLAIMS: list[tuple[str, Callable[..., list[Finding]]]] = [
    ("2_dewarp", lambda t, _: [claim_dewarp(t)]),
    ("1_initialization", lambda t, _: [claim_initialization(t, imu, what) for imu, what in IMU_VARIANTS]),
    ("3_curvature", lambda t, _: [claim_curvature(t)]),
    ("4_pseudo_epsilon", lambda t, _: [claim_epsilon(t)]),
    ("5_plane_to_plane", lambda t, _: [claim_plane_to_plane(t)]),
    ("6_features_init", lambda t, _: [claim_point_features(t)]),
    ("7_edges", lambda t, along_track: [claim_edges(t), claim_edges_measured(t, along_track)]),
]


def judge(tables: dict[str, dict], along_track: dict[str, float] | None = None) -> list[Finding]:
    """Every conclusion's findings, from the ablation tables (of one metric) keyed by spec stem, and each
    sequence's along-track planar information (lo_core.structure) for the measured edges finding."""
    findings = []
    for stem, rule in CLAIMS:
        table = tables.get(stem, {"entries": []})
        for finding in rule(table, along_track or {}):
            finding.experiment = stem
            finding.details["left_out"] = left_out(table)
            findings.append(finding)
    return sorted(findings, key=lambda f: f.number)
