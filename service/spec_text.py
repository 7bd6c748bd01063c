"""Reading a spec's text, YAML or JSON, for ``lobench run`` / ``submit`` and ``POST /experiments``.

Both parsers keep the last of two equal keys silently, so a spec with ``grid:`` written twice would
run half of what its author wrote: a repeated key is refused, naming it (and its line in YAML).
"""

from __future__ import annotations

import json

import yaml


class SpecTextError(ValueError):
    """Text that is not a spec's YAML or JSON: bad syntax, bad encoding, a repeated key, not a mapping."""

#: media types a request body may declare to be read as YAML (anything else is JSON)
YAML_MEDIA_TYPES = frozenset({"application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml"})


class _UniqueKeys(yaml.SafeLoader):
    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # '<<: *base' may be overridden below it
                    continue
                key = self.construct_object(key_node, deep=True)
                if isinstance(key, (list, dict)):
                    continue  # unhashable: the spec's validation refuses it with its field
                if key in seen:
                    raise SpecTextError(f"line {key_node.start_mark.line + 1}: the key {key!r} appears twice "
                                        "in one mapping")
                seen.add(key)
        return super().construct_mapping(node, deep)


def load_yaml(text: str | bytes) -> dict:
    """A spec's YAML (JSON is YAML too) -> its mapping."""
    try:
        return _mapping(yaml.load(text, Loader=_UniqueKeys))  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as e:
        raise SpecTextError(f"not valid YAML/JSON: {e}") from None
    except RecursionError:
        raise SpecTextError("nested too deeply to parse") from None


def _unique_pairs(pairs):
    # one pass: a body under the size limit can hold ~100,000 keys in one object (counting each key
    # against the list took a minute of CPU for 60,000)
    mapping = dict(pairs)
    if len(mapping) < len(pairs):
        seen, repeated = set(), set()
        for key, _ in pairs:
            (repeated if key in seen else seen).add(key)
        raise SpecTextError(f"the key {sorted(repeated)[0]!r} appears twice in one object")
    return mapping


def load_json(text: str | bytes) -> dict:
    """A spec's JSON -> its mapping (bad syntax is named by line and column)."""
    if not text.strip():
        raise SpecTextError("empty: a spec is required")
    try:
        return _mapping(json.loads(text, object_pairs_hook=_unique_pairs))
    except json.JSONDecodeError as e:
        raise SpecTextError(f"not valid JSON: {e.msg} (line {e.lineno}, column {e.colno})") from None
    except UnicodeDecodeError:
        raise SpecTextError("not valid JSON: not UTF-8 text") from None
    except RecursionError:
        raise SpecTextError("nested too deeply to parse") from None


def _mapping(data) -> dict:
    if not isinstance(data, dict):
        raise SpecTextError(f"a spec is a mapping of its fields (name, sequences, grid, ...), not {type(data).__name__}")
    return data
