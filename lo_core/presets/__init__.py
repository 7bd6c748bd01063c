"""Named partial configurations, one YAML file each beside this module.

``reference_loam`` sets lo_core to the registration of the paper's reference
LOAM (see docs/reference-fidelity.md); ``examples/configs/`` links to the same
files so they also work with ``lobench odometry --config``. A spec names one
with ``preset:``; its ``base:`` then overrides the preset field by field.
"""

from __future__ import annotations

from importlib.resources import files
from typing import Any

import yaml


def preset_names() -> list[str]:
    return sorted(p.name.removesuffix(".yaml") for p in files(__name__).iterdir() if p.name.endswith(".yaml"))


def load_preset(name: str) -> dict[str, Any]:
    """The preset's nested partial configuration; KeyError for an unknown name."""
    if name not in preset_names():
        raise KeyError(f"unknown preset {name!r}; presets: {', '.join(preset_names())}")
    return yaml.safe_load(files(__name__).joinpath(f"{name}.yaml").read_text()) or {}


def merged(preset: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """``base`` over ``preset``, section by section."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in preset.items()}
    for key, value in base.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out
