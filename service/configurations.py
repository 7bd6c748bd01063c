"""A pipeline's configurations, one per grid point, built fast and exactly as validating each would.

Validating a whole lo_core configuration costs about 100 µs, and a 100,000-point grid cannot spend
that per point. Most of it is the sections (``preprocess``, ``features``, ``registration``, ...),
which a grid changes a few at a time. So :class:`Configurations` validates each top-level section once
per distinct setting of its own fields (with that section's own checks), builds the configuration
from those validated sections (pydantic takes a section's instance without validating it again, so
only the checks across sections run per point, and only if the configuration has any), and joins its
canonical JSON from each section's JSON, written once. A configuration without sections (kiss_icp's) is validated whole, which is cheap.
``tests/test_configurations.py`` holds the fast path to the slow one on random grids.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from pydantic import BaseModel

from lo_core.config import config_from_overrides
from lo_core.presets import merged
from lo_core.registry import SCAN_TIMEOUT_S, get_pipeline
from lo_core.run import RunSpec


@dataclass(frozen=True)
class ConfiguredPipeline:
    """A pipeline with its parameters: what one run computes, without the sequence (what the
    leaderboard ranks by :attr:`config_key`). ``params_json`` is the configuration's canonical JSON
    (pydantic's, fields in declared order)."""

    pipeline: str
    params_json: str

    @classmethod
    def of(cls, pipeline: str, params: dict[str, Any]) -> ConfiguredPipeline:
        """From parameters as stored (a run's ``params``), in their pipeline's canonical form."""
        return cls(pipeline, get_pipeline(pipeline).config_model.model_validate(params).model_dump_json())

    @cached_property
    def params(self) -> dict[str, Any]:
        return json.loads(self.params_json)

    @cached_property
    def config_key(self) -> str:
        return hashlib.sha256(f"{self.pipeline}|{self.params_json}".encode()).hexdigest()

    def run_spec(self, scans: int, threads: int = 1, scan_timeout_s: float = SCAN_TIMEOUT_S) -> RunSpec:
        config = get_pipeline(self.pipeline).config_model.model_validate_json(self.params_json)
        return RunSpec(self.pipeline, config, scans=scans, threads=threads, scan_timeout_s=scan_timeout_s)


class SectionError(ValueError):
    """A section's settings failed its checks: ``errors`` as pydantic's, located in the whole configuration."""

    def __init__(self, errors: list[dict]):
        self.located = errors
        super().__init__(errors[0]["msg"])

    def errors(self) -> list[dict]:
        return self.located


def _is_section(annotation: Any) -> bool:
    return isinstance(annotation, type) and issubclass(annotation, BaseModel)


def _frozen(value: Any) -> Any:
    """A hashable stand-in for a setting's value (lists and dicts as tuples) that two values share only
    if they are written alike: the type is part of it (1 and True and 1.0 are equal in Python), and a
    float is its repr (-0.0 equals 0.0, but is written "-0.0")."""
    if isinstance(value, dict):
        return tuple(sorted((k, _frozen(v)) for k, v in value.items()))
    if isinstance(value, list):
        return ("__list__", *(_frozen(v) for v in value))
    return (type(value).__name__, repr(value) if isinstance(value, float) else value)


class Configurations:
    """Builds ``pipeline``'s configuration for each grid point from ``base`` (a partial, nested dict, as
    ``AblationSpec.base_config`` gives) and the point's dotted-key settings.

    :meth:`build` raises what validating the whole configuration would raise: pydantic's
    ``ValidationError`` (or :class:`SectionError`, with the same ``errors()``) or ``ValueError``."""

    def __init__(self, pipeline: str, base: dict[str, Any]):
        self.pipeline = pipeline
        self.model = get_pipeline(pipeline).config_model
        # the base over the defaults, not validated alone: a base may be valid only with what each point sets
        self.base = merged(self.model().model_dump(mode="json"), base)
        fields = self.model.model_fields
        self.sections = {name: f.annotation for name, f in fields.items() if _is_section(f.annotation)}
        self.fast = bool(self.sections) and len(self.sections) == len(fields)
        self._sections: dict[tuple, tuple[BaseModel, str]] = {}
        self._checked = False
        # checks of the whole configuration (a model validator of its own) run per point; section checks do not
        self._checks_across_sections = bool(self.model.__pydantic_decorators__.model_validators)

    def build(self, settings: dict[str, Any]) -> ConfiguredPipeline:
        by_section = self._split(settings) if self.fast else None
        if by_section is None:
            return self._slow(settings)
        parts = [self._section(name, by_section.get(name, {})) for name in self.sections]
        return self._joined(parts) or self._slow(settings)

    def build_grid(self, axes: list[list[dict[str, Any]]]) -> Iterator[ConfiguredPipeline]:
        """:meth:`build` for every point of the product of ``axes`` (each axis a list of its variants' dotted
        settings; a point's settings are its variants' merged in axis order, later axes winning), in
        ``itertools.product`` order. A section's part is found by the choices of the axes that set its
        fields, so a point costs a few lookups and one join: nothing is validated twice."""
        by_section = [[self._split(settings) for settings in axis] for axis in axes]
        if not self.fast or any(split is None for axis in by_section for split in axis):
            for combo in itertools.product(*axes):
                yield self.build({k: v for settings in combo for k, v in settings.items()})
            return
        setting = self._axes_setting(by_section)
        chosen: dict[tuple, tuple[BaseModel, str]] = {}
        for point in itertools.product(*(range(len(axis)) for axis in axes)):
            parts = []
            for name, axes_of in setting.items():
                key = (name, *(point[a] for a in axes_of))
                part = chosen.get(key)
                if part is None:
                    merged: dict[str, Any] = {}
                    for a in axes_of:
                        merged.update(by_section[a][point[a]].get(name, {}))
                    part = chosen[key] = self._section(name, merged)
                parts.append(part)
            joined = self._joined(parts)
            yield joined or self._slow({k: v for a, i in enumerate(point) for k, v in axes[a][i].items()})

    def check_grid(self, axes: list[list[dict[str, Any]]]) -> bool:
        """Whether every point of :meth:`build_grid`'s grid is valid, judged without building them: True
        when each section's distinct settings (the choices of the axes that set its fields) pass its
        checks, which is every point's validation where the configuration has no checks across sections;
        False when a section fails, or the grid cannot be judged this way (then build the points)."""
        return self.grid_parts(axes) is not None

    def grid_parts(self, axes: list[list[dict[str, Any]]]) -> list[tuple[str, list[int], dict[tuple, str]]] | None:
        """The grid's configurations as parts, without building a point: for each section, in order, the
        axes setting its fields and its JSON for each choice of theirs (variant indices, in axis order); a
        point's canonical JSON is ``{"section": part, ...}`` of its choices, as :meth:`build_grid` joins
        it. None when a section's settings fail, or the grid cannot be split this way (:meth:`check_grid`)."""
        by_section = [[self._split(settings) for settings in axis] for axis in axes]
        if not self.fast or self._checks_across_sections or any(split is None for axis in by_section for split in axis):
            return None
        parts, first = [], []
        for name, axes_of in self._axes_setting(by_section).items():
            jsons: dict[tuple, str] = {}
            for choice in itertools.product(*(range(len(axes[a])) for a in axes_of)):
                merged: dict[str, Any] = {}
                for a, i in zip(axes_of, choice):
                    merged.update(by_section[a][i].get(name, {}))
                try:
                    part = self._section(name, merged)
                except ValueError:
                    return None
                jsons[choice] = part[1]
                if len(jsons) == 1:
                    first.append(part)
            parts.append((name, axes_of, jsons))
        # the joined JSON must be pydantic's: checked on one point, as build_grid checks its first
        return parts if self._joined(first) is not None else None

    def _axes_setting(self, by_section: list[list[dict[str, dict[str, Any]]]]) -> dict[str, list[int]]:
        """For each section, the axes setting any of its fields: their choices name its part."""
        return {name: [a for a, axis in enumerate(by_section) if any(name in split for split in axis)]
                for name in self.sections}

    def _split(self, settings: dict[str, Any]) -> dict[str, dict[str, Any]] | None:
        """Dotted settings by section (``{"registration": {"epsilon": 0.1}}``); None if one is not in a section."""
        out: dict[str, dict[str, Any]] = {}
        for path, value in settings.items():
            head, _, rest = path.partition(".")
            if head not in self.sections or not rest:
                return None
            out.setdefault(head, {})[rest] = value
        return out

    def _joined(self, parts: list[tuple[BaseModel, str]]) -> ConfiguredPipeline | None:
        """The configuration of validated sections, its JSON joined from theirs; None if the fast path turned
        out not to write pydantic's JSON (checked once per builder)."""
        if self._checks_across_sections or not self._checked:
            config = self.model(**{name: part[0] for name, part in zip(self.sections, parts)})
        params_json = "{" + ",".join(f'"{name}":{part[1]}' for name, part in zip(self.sections, parts)) + "}"
        if not self._checked:
            if params_json != config.model_dump_json():
                self.fast = False
                return None
            self._checked = True
        return ConfiguredPipeline(self.pipeline, params_json)

    def _slow(self, settings: dict[str, Any]) -> ConfiguredPipeline:
        config = config_from_overrides(self.model, self.base, settings)
        return ConfiguredPipeline(self.pipeline, config.model_dump_json())

    def _section(self, name: str, settings: dict[str, Any]) -> tuple[BaseModel, str]:
        # in the order the grid's axes set them (the same for every point; another order only caches twice)
        key = (name, tuple((path, _frozen(v)) for path, v in settings.items()))
        found = self._sections.get(key)
        if found is None:
            model = self.sections[name]
            try:
                section = config_from_overrides(model, self.base[name], settings)
            except ValueError as e:
                errors = getattr(e, "errors", None)
                if not callable(errors):
                    raise
                raise SectionError([{**err, "loc": (name, *err["loc"])} for err in errors()]) from None
            found = self._sections[key] = (section, section.model_dump_json())
        return found
