"""Every odometry pipeline lo-bench can run, by name.

An entry is a name, a typed configuration model with defaults, and a builder
that turns a configuration and a sequence into a :class:`~lo_core.odometry.Pipeline`.
The CLI, specs, the service and the leaderboard look pipelines up here, so no
other module tests a pipeline's name:

* ``lo_core``: this project's pipeline (:class:`~lo_core.config.PipelineConfig`);
* ``kiss_icp``: the kiss-icp Python package, the reference baseline;
* ``evalio/<name>``: evalio's compiled pipelines (``loam``, ``kiss``, ``genz``,
  ``mad``, ``ct``, ``dlio``, ``form``, ``liosam``), when the ``evalio`` extra is
  installed. Their configuration models are built from evalio's own typed
  defaults, and they run in a process of their own (:mod:`lo_core.isolated`):
  a crash or a hang in compiled code fails the run, never the process running it.

evalio's ``register_pipeline`` / ``get_pipeline`` / ``default_params`` is the model.
"""

from __future__ import annotations

import difflib
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cache
from typing import Any

from pydantic import BaseModel, ConfigDict, create_model

from lo_core.config import PipelineConfig, config_from_overrides
from lo_core.evalio_pipeline import PREFIX as EVALIO_PREFIX
from lo_core.evalio_pipeline import evalio_kit, evalio_missing
from lo_core.odometry import Pipeline
from lo_core.sequence import Sequence

#: default seconds a pipeline running in its own process may take over one scan (and to start)
SCAN_TIMEOUT_S = 60.0
MAX_NAME_CHARS = 32  # service.models.Run.pipeline


@dataclass(frozen=True)
class PipelineEntry:
    name: str
    summary: str
    config_model: type[BaseModel]
    #: (configuration, sequence, threads, scan timeout in seconds) -> a pipeline ready for the first scan
    build: Callable[[Any, Sequence, int, float], Pipeline]
    version: Callable[[], str]
    #: ``field = value`` for every setting that reads ground truth while the pipeline runs
    oracle_fields: Callable[[Any], list[str]] = field(default=lambda config: [])
    #: what a leaderboard calls the entry at its default configuration
    default_label: str = "defaults"
    #: named partial configurations (``preset:`` in a spec, ``--preset`` on the command line)
    preset_names: Callable[[], list[str]] = field(default=lambda: [])
    load_preset: Callable[[str], dict[str, Any]] | None = None
    #: where the pipeline's code is published
    url: str = ""

    def config(self, params: dict[str, Any] | None = None, overrides: dict[str, Any] | None = None) -> BaseModel:
        """A validated configuration from a (partial, nested) dict plus dotted-key overrides."""
        return config_from_overrides(self.config_model, params, overrides)

    def default_params(self) -> dict[str, Any]:
        return self.config_model().model_dump(mode="json")

    def listing(self) -> dict[str, Any]:
        """What ``lobench pipelines list --json`` and ``GET /pipelines`` show of the entry."""
        return {"name": self.name, "version": self.version(), "summary": self.summary, "url": self.url,
                "presets": self.preset_names(), "params": self.default_params(),
                "schema": self.config_model.model_json_schema()}

    def describe(self, params: dict[str, Any]) -> str:
        """The configuration as its differences from the defaults: what a reader needs to tell entries apart.
        Not validated: params stored by an older version still describe themselves."""
        default = dict(flat_fields(self.default_params()))
        given = dict(flat_fields(params))
        diffs = [f"{path}={value_label(value)}" for path, value in given.items() if default.get(path) != value]
        return f"{self.name} " + (", ".join(diffs) if diffs else f"({self.default_label})")


class UnknownPipelineError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


_ENTRIES: dict[str, PipelineEntry] = {}


def register_pipeline(entry: PipelineEntry) -> PipelineEntry:
    if entry.name in _ENTRIES:
        raise ValueError(f"a pipeline named {entry.name!r} is registered already")
    if len(entry.name) > MAX_NAME_CHARS:
        raise ValueError(f"{entry.name!r}: a pipeline's name is stored with each run, at most {MAX_NAME_CHARS} characters")
    if "." in entry.name:
        raise ValueError(f"{entry.name!r}: a pipeline's name prefixes its fields with a dot, so it has none")
    # a version is asked for once per planned run: look it up once per process
    entry = replace(entry, version=cache(entry.version))
    _ENTRIES[entry.name] = entry
    return entry


def get_pipeline(name: str) -> PipelineEntry:
    if name not in _ENTRIES:
        _register_evalio()  # only when asked for: importing evalio takes half a second
    try:
        return _ENTRIES[name]
    except KeyError:
        missing = evalio_missing() if name.startswith(EVALIO_PREFIX) else None
        hint = f" ({missing})" if missing else ""
        near = [n for n in _ENTRIES if n.endswith("/" + name) or n.startswith(name + "_")]
        near += [n for n in difflib.get_close_matches(name, list(_ENTRIES), 2) if n not in near]
        if near:
            hint += f" (did you mean {' or '.join(near[:3])}?)"
        raise UnknownPipelineError(f"unknown pipeline {name!r}{hint}; registered: {', '.join(pipeline_names())}") from None


def pipeline_names() -> list[str]:
    _register_evalio()
    return list(_ENTRIES)


def split_pipeline_prefix(key: str) -> tuple[str | None, str]:
    """``("evalio/genz", "voxel_size")`` for ``evalio/genz.voxel_size``; ``(None, key)`` where no
    registered pipeline's name prefixes the key."""
    head, sep, rest = key.partition(".")
    _register_evalio()
    if sep and head in _ENTRIES:
        return head, rest
    return None, key


# --------------------------------------------------------------------------- the entries


def _build_lo_core(config: PipelineConfig, sequence: Sequence, threads: int, scan_timeout_s: float) -> Pipeline:
    import numba

    from lo_core.pipeline import LidarOdometry

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    return LidarOdometry(config, sequence)


def _lo_core_version() -> str:
    from lo_core import __version__

    return __version__


def _build_kiss_icp(config, sequence: Sequence, threads: int, scan_timeout_s: float) -> Pipeline:
    from lo_core.kiss_icp_baseline import KissIcpPipeline

    return KissIcpPipeline(sequence.lidar, config, threads=threads)


def _kiss_icp_version() -> str:
    from importlib.metadata import version

    return version("kiss-icp")


def _register_builtin() -> None:
    from lo_core.kiss_icp_baseline import KissIcpConfig

    from lo_core import presets

    register_pipeline(PipelineEntry(
        "lo_core", "the paper's blocks: dewarping, initialization, curvature, features, residual",
        PipelineConfig, _build_lo_core, _lo_core_version,
        oracle_fields=PipelineConfig.oracle_fields, default_label="paper base case",
        preset_names=presets.preset_names, load_preset=presets.load_preset,
    ))
    register_pipeline(PipelineEntry(
        "kiss_icp", "kiss-icp's Python package (point-to-point ICP on an adaptive voxel map), the reference baseline",
        KissIcpConfig, _build_kiss_icp, _kiss_icp_version, url="https://github.com/PRBonn/kiss-icp",
    ))


_EVALIO_LOCK = threading.Lock()
_evalio_registered = False


def _register_evalio() -> None:
    """Once per process, and only once however many threads ask at the same moment (the API's do); after
    that a flag read, with no lock (expanding a grid asks for every run)."""
    global _evalio_registered
    if _evalio_registered:
        return
    with _EVALIO_LOCK:
        if _evalio_registered:
            return
        if not evalio_missing():
            _register_evalio_entries()
        _evalio_registered = True  # only once the entries are there: a thread that sees it may use them


def _register_evalio_entries() -> None:
    import evalio.pipelines as pipelines

    for name in sorted(pipelines.all_pipelines()):
        cls = pipelines.get_pipeline(name)
        first_sentence = (cls.__doc__ or name).strip().split(". ")[0].rstrip(".")
        register_pipeline(PipelineEntry(
            EVALIO_PREFIX + name, f"{first_sentence} (evalio's build)",
            _evalio_model(name, dict(cls.default_params())), _evalio_builder(name), _evalio_version(name),
            url=str(cls.url()),
        ))


def _evalio_model(name: str, defaults: dict[str, Any]) -> type[BaseModel]:
    """A pydantic model of an evalio pipeline's parameters, typed by its defaults (bool, int, float, str)."""
    fields = {key: (type(value), value) for key, value in sorted(defaults.items())}
    model_name = "Evalio" + "".join(part.capitalize() for part in name.split("_")) + "Config"
    return create_model(model_name, __config__=ConfigDict(extra="forbid", strict=False), **fields)


def _evalio_builder(name: str):
    def build(config: BaseModel, sequence: Sequence, threads: int, scan_timeout_s: float) -> Pipeline:
        from lo_core.isolated import IsolatedPipeline

        return IsolatedPipeline(EVALIO_PREFIX + name, "lo_core.evalio_pipeline:EvalioPipeline",
                                (name, config.model_dump(mode="json"), *evalio_kit(sequence)),
                                scan_timeout_s=scan_timeout_s)

    return build


def _evalio_version(name: str) -> Callable[[], str]:
    def version() -> str:
        import evalio.pipelines as pipelines

        return str(pipelines.get_pipeline(name).version())

    return version


def flat_fields(params: dict, prefix: str = ""):
    """``(dotted path, value)`` of every leaf of a nested configuration, in sorted order."""
    for k, v in sorted(params.items()):
        if isinstance(v, dict):
            yield from flat_fields(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def value_label(value: Any) -> str:
    """A configuration value as grid labels and leaderboard entries show it: lists joined by '+'."""
    if isinstance(value, (list, tuple)):
        return "+".join(value_label(v) for v in value)
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


_register_builtin()
