"""Named sequences: ``dataset/sequence`` -> a :class:`~lo_core.sequence.Sequence`.

Sources register a *provider*, a function returning ``{name: factory}``; the
catalogue asks each provider lazily so importing it stays cheap.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Callable

from lo_core.sequence import Sequence

Factory = Callable[[], Sequence]
Provider = Callable[[], dict[str, Factory]]

_providers: list[Provider] = []


class UnknownSequenceError(LookupError):
    def __init__(self, name: str, known: list[str]):
        self.name = name
        self.known = known
        super().__init__(f"unknown sequence {name!r}; known sequences: {', '.join(known)}")


def register_provider(provider: Provider) -> None:
    if provider not in _providers:
        _providers.append(provider)


def _builtin_providers() -> None:
    from lo_core.datasets import public_sequences
    from lo_core.datasets.evalio_adapter import evalio_sequences
    from lo_core.simulator.catalogue import synthetic_sequences

    register_provider(synthetic_sequences)
    register_provider(public_sequences)
    register_provider(evalio_sequences)


def _all() -> dict[str, Factory]:
    _builtin_providers()
    entries: dict[str, Factory] = {}
    for provider in _providers:
        entries.update(provider())
    return entries


def sequence_names() -> list[str]:
    return sorted(_all())


def expand(pattern: str) -> list[str]:
    """Names matching a glob such as ``synthetic/*``; an exact name must exist."""
    names = sequence_names()
    if any(ch in pattern for ch in "*?["):
        return [n for n in names if fnmatch.fnmatchcase(n, pattern)]
    if pattern not in names:
        raise UnknownSequenceError(pattern, names)
    return [pattern]


def open_sequence(name: str) -> Sequence:
    entries = _all()
    try:
        factory = entries[name]
    except KeyError:
        raise UnknownSequenceError(name, sorted(entries)) from None
    return factory()
