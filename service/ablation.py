"""Ablation specifications and their expansion into runs.

A spec names sequences, a pipeline, a base configuration and a grid; the runs
are the cartesian product of the grid's axes over the sequences. An axis is
either a dotted configuration field with a list of values (each value labels
itself) or a mapping ``label -> value``; an axis that is not a field (e.g.
``residual``) maps labels to dicts of field overrides, so one variant can set
several fields.

Fields belong to the spec's ``pipeline`` (``lo_core`` unless it says otherwise),
as do ``base`` and ``preset``. The axis ``pipeline`` switches between registered
pipelines (``lobench pipelines list``) inside one experiment; another
pipeline's fields carry its name as a prefix (``kiss_icp.deskew``,
``evalio/genz.voxel_size``), in the grid and in ``base``, and a named variant of
the ``pipeline`` axis may set them relative to it
(``kiss_deskew: {pipeline: kiss_icp, deskew: true}``).

Every planned run carries a *key*: the hash of everything that determines its
result. Equal keys are one computation, whichever experiment asked for it.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError, field_validator, model_validator

from lo_core import __version__ as ALGORITHM_VERSION
from lo_core import source_digest
from lo_core.catalogue import expand as expand_sequences
from lo_core.catalogue import open_sequence
from lo_core.datasets import DatasetFilesMissing
from lo_core.metrics import metric_name, parse_metric
from lo_core.presets import merged
from lo_core.registry import (UnknownPipelineError, get_pipeline, pipeline_names,
                              split_pipeline_prefix, value_label)
from service.configurations import Configurations, ConfiguredPipeline

MAX_AXES = 12
MAX_VALUES_PER_AXIS = 1000
#: deeper than any spec needs (grid.axis.label.field: [values] is five levels)
MAX_DEPTH = 16
#: more values than any spec needs (12 axes of 1000 values, 1000 sequences, a full base configuration)
MAX_VALUES = 100_000
#: a grid point's label is stored with each of its runs (``experiment_runs.variant``)
MAX_VARIANT_CHARS = 500


class SpecError(ValueError):
    """A spec that cannot be run; ``field`` is the dotted path at fault."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class AblationSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, max_length=200)
    description: str = Field("", max_length=5000)
    sequences: list[str] = Field(min_length=1, max_length=1000, description="catalogue names or globs")
    pipeline: str = Field("lo_core", description="a registered pipeline (lobench pipelines list)")
    preset: str | None = Field(None, description="a named partial configuration of the pipeline, under base "
                               "(lo_core's: lobench pipelines list)")
    base: dict[str, Any] = Field(default_factory=dict, description="a partial configuration of the pipeline; "
                                 "sections named after another pipeline configure that one")
    grid: dict[str, list[Any] | dict[str, Any]] = Field(default_factory=dict, max_length=MAX_AXES)
    #: axis -> label of the grid point percent change is measured against; axes left
    #: out are compared within their own value (e.g. per feature set)
    baseline: dict[str, Any] = Field(default_factory=dict)
    metrics: list[str] = Field(default_factory=lambda: ["rte_trans_m@10s"], min_length=1, max_length=50)
    scans: StrictInt | None = Field(None, ge=1, le=1_000_000, description="at most this many scans per sequence")

    @field_validator("pipeline")
    @classmethod
    def _known_pipeline(cls, v: str) -> str:
        try:
            get_pipeline(v)
        except UnknownPipelineError as e:
            raise ValueError(str(e)) from None
        return v

    @model_validator(mode="after")
    def _known_preset(self) -> AblationSpec:
        names = get_pipeline(self.pipeline).preset_names()
        if self.preset is not None and self.preset not in names:
            raise SpecError("preset", f"{self.pipeline}'s presets are {', '.join(names) or 'none'}, not {self.preset!r}")
        return self

    def base_config(self, pipeline: str | None = None) -> dict[str, Any]:
        """The partial configuration every grid point of ``pipeline`` (the spec's own by default) starts
        from: its section of ``base`` (``base: {kiss_icp.deskew: true}``), over, for the spec's own
        pipeline, the rest of ``base`` over the preset."""
        pipeline = pipeline or self.pipeline
        base = undotted(self.base)
        section = base.get(pipeline, {})
        if not isinstance(section, dict):
            raise SpecError(f"base.{pipeline}", "must map that pipeline's fields to values")
        if pipeline != self.pipeline:
            return section
        names = set(pipeline_names())
        own = {k: v for k, v in base.items() if k not in names}
        if self.preset:
            own = merged(get_pipeline(pipeline).load_preset(self.preset), own)
        return merged(own, section)

    @field_validator("metrics")
    @classmethod
    def _known_metrics(cls, v: list[str]) -> list[str]:
        return [metric_name(*parse_metric(m)) for m in v]

    @model_validator(mode="after")
    def _grid_shape(self) -> AblationSpec:
        for axis, values in self.grid.items():
            if len(values) == 0:
                raise SpecError(f"grid.{axis}", "an axis needs at least one value (zero values make zero runs)")
            if len(values) > MAX_VALUES_PER_AXIS:
                raise SpecError(f"grid.{axis}", f"at most {MAX_VALUES_PER_AXIS} values per axis")
        for axis, label in self.baseline.items():
            if axis not in self.grid:
                raise SpecError(f"baseline.{axis}", f"not a grid axis; axes: {', '.join(self.grid) or 'none'}")
            variants = axis_variants(axis, self.grid[axis], self.pipeline)
            if value_label(label) not in variants:
                raise SpecError(f"baseline.{axis}", f"{label!r} is not one of the axis' values {list(variants)}")
        return self

    @property
    def primary_metric(self) -> str:
        return self.metrics[0]

    def run_count_bound(self, sequences: int) -> int:
        return sequences * math.prod(len(v) for v in self.grid.values())


@dataclass(frozen=True)
class SequenceIdentity:
    name: str
    dataset: str
    digest: str
    scan_count: int


@dataclass(frozen=True)
class PlannedRun:
    variant: str  # "axis=label,axis=label" ("base" for an empty grid)
    point: dict[str, str]
    sequence: SequenceIdentity
    definition: ConfiguredPipeline
    scans: int

    @cached_property
    def key(self) -> str:
        return run_key(self.definition, self.sequence, self.scans)


def _version_of(pipeline: str) -> str:
    """A pipeline's version (part of every run key), asked once per registered entry."""
    return _entry_version(get_pipeline(pipeline))


@lru_cache(maxsize=64)
def _entry_version(entry) -> str:
    return entry.version()


def run_key(definition: ConfiguredPipeline, sequence: SequenceIdentity, scans: int) -> str:
    """Everything the result depends on: the pipeline, its version and parameters, the data, the
    harness (alignment, metrics: lo-bench's version)."""
    identity = "|".join((definition.pipeline, _version_of(definition.pipeline), definition.params_json,
                         sequence.name, sequence.digest, str(scans), ALGORITHM_VERSION))
    return hashlib.sha256(identity.encode()).hexdigest()


def parse_spec(data: Any) -> AblationSpec:
    """Validate a spec from parsed YAML/JSON; errors name the field path."""
    if not isinstance(data, dict):
        raise SpecError("spec", "must be a mapping with at least 'name' and 'sequences'")
    _refuse_unstorable(data)
    try:
        return AblationSpec.model_validate(data)
    except ValidationError as e:
        first = e.errors()[0]
        ctx_error = (first.get("ctx") or {}).get("error")
        if isinstance(ctx_error, SpecError):
            raise ctx_error from None
        # pydantic names the union member that failed (``list[any]``); the user's path has no such part
        path = [str(p) for p in first["loc"] if "[" not in str(p)]
        raise SpecError(".".join(path) or "spec", first["msg"]) from None


def expand(spec: AblationSpec, max_runs: int) -> list[PlannedRun]:
    """Every (grid point, sequence) of the spec as a planned run, validated."""
    return list(planned_runs(spec, max_runs))


def planned_runs(spec: AblationSpec, max_runs: int) -> Iterator[PlannedRun]:
    """:func:`expand`'s runs one grid point at a time, so a submission can store them as they come without
    holding them all. The spec's size and sequences are checked here; each grid point as it comes."""
    return prepare_grid(spec, max_runs).runs()


@dataclass(frozen=True)
class Grid:
    """A spec's grid over its sequences, its size and sequences checked: what expanding it into runs and
    checking its points both start from."""

    spec: AblationSpec
    identities: list[SequenceIdentity]
    #: (axis, label -> that variant's settings), in the grid's order
    axes: list[tuple[str, dict[str, dict[str, Any]]]]

    @property
    def run_count(self) -> int:
        """Grid points times sequences (points with equal configurations share their runs)."""
        return self.spec.run_count_bound(len(self.identities))

    @cached_property
    def _ambiguous(self) -> bool:
        # axis names and an axis' labels are distinct, so grid points' labels can only collide when a name
        # or label holds ',' or '=': only then are the labels remembered (a large grid's would all be held)
        return any(mark in text for axis, variants in self.axes for text in (axis, *variants) for mark in ",=")

    def runs(self) -> Iterator[PlannedRun]:
        return _runs_of_points(self.spec, _definitions(self.spec, self.axes), self.identities,
                               {} if self._ambiguous else None)

    def check(self) -> None:
        """Raise the SpecError expanding every run would raise (the first failing grid point's), without
        building every point where the grid allows: each section's distinct settings are validated once
        (:attr:`section_parts`). Grids it cannot judge that way, and failing ones (so that the error names
        the first failing point, as expanding does), are expanded point by point."""
        if self.section_parts is None:
            for _ in self.runs():
                pass

    @cached_property
    def section_parts(self) -> list[tuple[str, list[int], dict[tuple, str]]] | None:
        """Every point's configuration as parts (``Configurations.grid_parts``: each section's JSON per choice
        of the axes setting it), validated; None where the grid cannot be judged by sections (a ``pipeline``
        axis, labels that may collide or are too long, checks across sections) or a section fails."""
        spec = self.spec
        if self._ambiguous or any("pipeline" in setting for _, variants in self.axes for setting in variants.values()):
            return None
        longest = len(",".join(max((f"{axis}={label}" for label in variants), key=len) for axis, variants in self.axes))
        if longest > MAX_VARIANT_CHARS:
            return None
        own = [[_own_settings(spec, setting, spec.pipeline) for setting in variants.values()] for _, variants in self.axes]
        try:
            return _configurations(spec, spec.pipeline).grid_parts(own)
        except SpecError:
            return None  # the base itself: expanding names it as it would

    @property
    def pipeline_version(self) -> str:
        return _version_of(self.spec.pipeline)

    @cached_property
    def runs_digest(self) -> str:
        """sha256 of everything the grid's run keys are made of, short of expanding it: the spec, lo-bench's
        version and source, the versions of its pipelines and its sequences' identities. Equal digests, the
        same runs: a spec submitted again is found by it without expanding the grid again."""
        pipelines = sorted({self.spec.pipeline} | {setting["pipeline"] for _, variants in self.axes
                                                   for setting in variants.values() if "pipeline" in setting})
        identity = json.dumps({
            "spec": self.spec.model_dump(mode="json"), "lobench": ALGORITHM_VERSION, "source": source_digest(),
            "pipelines": {name: _version_of(name) for name in pipelines},
            "sequences": [[s.name, s.dataset, s.digest, s.scan_count] for s in self.identities],
        }, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(identity.encode()).hexdigest()


def prepare_grid(spec: AblationSpec, max_runs: int) -> Grid:
    """The spec's grid, its size checked against ``max_runs`` and its sequences opened (SpecError if not)."""
    names = _sequence_names(spec)
    bound = spec.run_count_bound(len(names))
    if bound > max_runs:
        raise SpecError("grid", f"the spec expands to {bound} runs, more than the limit of {max_runs}")
    identities = []
    for name in names:
        try:
            identities.append(sequence_identity(name))
        except DatasetFilesMissing as e:  # the spec's author may be a service's user: no server paths
            raise SpecError("sequences", f"{name}: {e.without_paths()}") from None
        except (FileNotFoundError, LookupError, ValueError) as e:  # data missing or unreadable where the spec is expanded
            raise SpecError("sequences", f"{name}: {e}") from None
    return Grid(spec, identities, [(axis, axis_variants(axis, values, spec.pipeline)) for axis, values in spec.grid.items()])


def _runs_of_points(spec: AblationSpec, definitions, identities: list[SequenceIdentity],
                    seen: dict[str, dict[str, str]] | None) -> Iterator[PlannedRun]:
    """The runs of each grid point on each sequence; ``seen`` (when labels may collide) is where the
    labels met so far are kept."""
    for point, definition in definitions:
        variant = variant_label(point)
        if len(variant) > MAX_VARIANT_CHARS:
            raise SpecError("grid", f"the grid point {variant[:60]}... is labelled with {len(variant)} characters, "
                            f"more than {MAX_VARIANT_CHARS}: shorten its axis names or labels")
        if seen is not None:
            if variant in seen:
                raise SpecError("grid", f"two grid points are labelled {variant!r} ({seen[variant]} and {point}): "
                                "labels with ',' or '=' can read as other axes")
            seen[variant] = point
        for seq in identities:
            yield PlannedRun(variant, point, seq, definition, scans_on(spec, seq))


def scans_on(spec: AblationSpec, sequence: SequenceIdentity) -> int:
    """The scans a run of ``spec`` on ``sequence`` computes: its limit, or the whole sequence if shorter."""
    return sequence.scan_count if spec.scans is None else min(spec.scans, sequence.scan_count)


def variant_label(point: dict[str, str]) -> str:
    return ",".join(f"{axis}={label}" for axis, label in point.items()) or "base"


def baseline_point(spec: AblationSpec, point: dict[str, str]) -> dict[str, str]:
    """The grid point a variant is compared with: its own values, with the baseline's axes replaced."""
    return {**point, **{axis: value_label(label) for axis, label in spec.baseline.items()}}


def sequence_identity(name: str) -> SequenceIdentity:
    """Name, dataset, data digest and length; computed again when a dataset's files change (a digest
    hashes whole bags, so it is remembered for as long as their sizes and modification times hold)."""
    from lo_core.datasets import file_stamps

    return _identity(name, file_stamps(name))


@lru_cache(maxsize=4096)
def _identity(name: str, file_stamps: tuple) -> SequenceIdentity:
    seq = open_sequence(name)
    return SequenceIdentity(name, seq.dataset, seq.digest(), seq.scan_count())


# --------------------------------------------------------------------------- helpers


def _refuse_unstorable(spec: dict[str, Any]) -> None:
    """A SpecError at the first value JSON cannot carry (NaN, Infinity: Python's parser lets them through,
    and turns 1e999 into one), PostgreSQL cannot store (NUL in a string or key), or nested deeper than
    any spec needs (the configuration code that reads it recurses), or holding more values than any
    spec needs (a YAML file's aliases can make a small file a billion values: "billion laughs")."""
    todo: list[tuple[Any, str, int]] = [(spec, "", 0)]
    seen = 0
    while todo:  # not recursive: the nesting is as deep as the client made it
        value, path, depth = todo.pop()
        seen += 1
        if seen > MAX_VALUES:
            raise SpecError("spec", f"holds more than {MAX_VALUES} values (YAML aliases expanded): not a spec")
        if depth > MAX_DEPTH and isinstance(value, (dict, list)):
            raise SpecError(path, f"nested more than {MAX_DEPTH} levels deep")
        if isinstance(value, dict):
            for key, item in value.items():
                where = f"{path}.{key}" if path else str(key)
                if "\x00" in str(key):
                    raise SpecError(where.replace("\x00", "\\0"), "NUL characters are not accepted")
                todo.append((item, where, depth + 1))
        elif isinstance(value, list):
            todo.extend((item, f"{path}.{i}", depth + 1) for i, item in enumerate(value))
        elif isinstance(value, float) and not math.isfinite(value):
            raise SpecError(path, f"must be a finite number, not {value}")
        elif isinstance(value, str) and "\x00" in value:
            raise SpecError(path, "NUL characters are not accepted")


def undotted(partial: dict[str, Any]) -> dict[str, Any]:
    """A partial configuration with dotted keys (``dewarp.method: imu``, as the grid takes them) as nested
    sections, merged with its nested ones."""
    out: dict[str, Any] = {}
    for key, value in partial.items():
        *parents, leaf = str(key).split(".")
        nested: dict[str, Any] = {leaf: value}
        for parent in reversed(parents):
            nested = {parent: nested}
        out = merged(out, nested)
    return out


def _config_node(axis: str, pipeline: str) -> Any:
    """The type a dotted path names in ``pipeline``'s configuration, or in the configuration of the
    pipeline whose name prefixes it (a section's model, or a field's type); None where it names nothing."""
    prefix, path = split_pipeline_prefix(axis)
    node: Any = get_pipeline(prefix or pipeline).config_model
    for part in path.split("."):
        fields = getattr(node, "model_fields", None)
        if fields is None or part not in fields:
            return None
        node = fields[part].annotation
    return node


def _is_section(axis: str, pipeline: str) -> bool:
    return hasattr(_config_node(axis, pipeline), "model_fields")


def _is_field(axis: str, pipeline: str) -> bool:
    """A dotted path to one setting (not a whole section such as ``features``), or ``pipeline``."""
    if axis == "pipeline":
        return True
    node = _config_node(axis, pipeline)
    return node is not None and not hasattr(node, "model_fields")


def axis_variants(axis: str, values: list[Any] | dict[str, Any], pipeline: str = "lo_core") -> dict[str, dict[str, Any]]:
    """label -> field overrides of that value of the axis, in a spec whose pipeline is ``pipeline``."""
    field = _is_field(axis, pipeline)
    if isinstance(values, list):
        if not field:
            raise SpecError(f"grid.{axis}", f"{_not_a_field(axis, pipeline)}: give named variants "
                            "(label: {field: value, ...}) or use a dotted field such as registration.epsilon")
        variants = {value_label(v): {axis: v} for v in values}
        if len(variants) != len(values):
            raise SpecError(f"grid.{axis}", "values must be distinct")
        return variants
    out = {}
    for label, setting in values.items():
        if axis == "pipeline" and isinstance(setting, dict):
            out[str(label)] = _pipeline_variant(str(label), setting)
        elif field:
            out[str(label)] = {axis: setting}
        elif isinstance(setting, dict) and setting:
            # an axis named after a section (features:) may also name its fields relative to it
            section = _is_section(axis, pipeline)
            fields = {(f"{axis}.{k}" if section and not _is_field(k, pipeline) else k): v for k, v in setting.items()}
            bad = [k for k in fields if not _is_field(k, pipeline)]
            if bad:
                raise SpecError(f"grid.{axis}.{label}.{bad[0].removeprefix(axis + '.')}", _not_a_field(bad[0], pipeline))
            out[str(label)] = fields
        else:
            raise SpecError(f"grid.{axis}.{label}", "a named variant of a non-field axis must map fields to values")
    return out


def _not_a_field(axis: str, pipeline: str) -> str:
    prefix, _ = split_pipeline_prefix(axis)
    name = prefix or pipeline
    return f"not a configuration field of {name} (its fields: {', '.join(get_pipeline(name).config_model.model_fields)})"


def _pipeline_variant(label: str, setting: dict[str, Any]) -> dict[str, Any]:
    """``{pipeline: kiss_icp, deskew: true}`` as overrides ``{pipeline: kiss_icp, kiss_icp.deskew: true}``."""
    name = setting.get("pipeline")
    if not isinstance(name, str):
        raise SpecError(f"grid.pipeline.{label}", "a named variant of the pipeline axis names its pipeline: "
                        "{pipeline: NAME, field: value, ...}")
    try:
        get_pipeline(name)
    except UnknownPipelineError as e:
        raise SpecError(f"grid.pipeline.{label}.pipeline", str(e)) from None
    out: dict[str, Any] = {"pipeline": name}
    for key, value in setting.items():
        if key != "pipeline":
            if not _is_field(key, name):
                raise SpecError(f"grid.pipeline.{label}.{key}", _not_a_field(key, name))
            out[f"{name}.{key}"] = value
    return out


def _definitions(spec: AblationSpec, axes: list[tuple[str, dict[str, dict[str, Any]]]]):
    """(point, configured pipeline) for every grid point, in the product's order. Where no variant sets
    ``pipeline`` every point is the spec's pipeline, and the whole grid is built at once
    (:meth:`Configurations.build_grid`); with one, point by point."""
    names = [axis for axis, _ in axes]
    points = itertools.product(*(list(variants) for _, variants in axes))
    if any("pipeline" in setting for _, variants in axes for setting in variants.values()):
        builders: dict[str, Configurations] = {}
        for combo in itertools.product(*(list(variants.values()) for _, variants in axes)):
            point = dict(zip(names, next(points)))
            overrides = {k: v for setting in combo for k, v in setting.items()}
            yield point, _definition(spec, overrides, point, builders)
        return
    own = [[_own_settings(spec, setting, spec.pipeline) for setting in variants.values()] for _, variants in axes]
    built = _configurations(spec, spec.pipeline).build_grid(own)
    for labels in points:
        point = dict(zip(names, labels))
        try:
            yield point, next(built)
        except ValueError as e:
            raise _spec_error(e, point) from None


def _configurations(spec: AblationSpec, pipeline: str) -> Configurations:
    try:
        return Configurations(pipeline, spec.base_config(pipeline))
    except ValueError as e:
        raise _spec_error(e, {}) from None


def _own_settings(spec: AblationSpec, overrides: dict[str, Any], pipeline: str) -> dict[str, Any]:
    """A run's own fields of ``pipeline``: unprefixed ones if it is the spec's pipeline, and those its name prefixes."""
    own = {}
    for key, value in overrides.items():
        prefix, path = split_pipeline_prefix(key)
        if key != "pipeline" and (prefix or spec.pipeline) == pipeline:
            own[path] = value
    return own


def _definition(spec: AblationSpec, overrides: dict[str, Any], point: dict[str, str],
                builders: dict[str, Configurations]) -> ConfiguredPipeline:
    pipeline = overrides.get("pipeline", spec.pipeline)
    try:
        get_pipeline(pipeline)
    except UnknownPipelineError as e:
        raise SpecError("grid.pipeline", str(e)) from None
    if pipeline not in builders:
        builders[pipeline] = _configurations(spec, pipeline)
    try:
        return builders[pipeline].build(_own_settings(spec, overrides, pipeline))
    except ValueError as e:
        raise _spec_error(e, point) from None


def _spec_error(e: ValueError, point: dict[str, str]) -> SpecError:
    """A configuration's error as the spec's: located at the field (``base.`` where no grid point sets it)."""
    if isinstance(e, SpecError):
        return e
    where = f"grid point {variant_label(point)}" if point else "base"
    errors = getattr(e, "errors", None)
    if callable(errors):  # pydantic's, or a section's located as pydantic would
        first = errors()[0]
        path = ".".join(str(p) for p in first["loc"])
        return SpecError(f"base.{path}" if not point else path, f"{first['msg']} ({where})")
    return SpecError("grid", f"{e} ({where})")


def _sequence_names(spec: AblationSpec) -> list[str]:
    from lo_core.catalogue import UnknownSequenceError

    names: list[str] = []
    for i, pattern in enumerate(spec.sequences):
        try:
            matched = expand_sequences(pattern)
        except UnknownSequenceError as e:
            raise SpecError(f"sequences.{i}", str(e)) from None
        if not matched:
            raise SpecError(f"sequences.{i}", f"{pattern!r} matches no catalogue sequence")
        names.extend(n for n in matched if n not in names)
    return names
