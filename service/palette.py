"""The paper's dataset colours, the one place figures (reports, the dashboard) take them from.

The paper defines ``color0`` .. ``color9`` (the seaborn "colorblind" palette) and gives
each dataset of its Table I one of them, in the table's order: Newer College 2020 is
``color0``, ..., Botanic Garden ``color6``. A synthetic twin takes its real dataset's
colour (``SimulationSpec.twin_of``), so a figure of the twins reads like the paper's.
"""

from __future__ import annotations

from functools import cache

from lo_core.datasets import DATASETS
from lo_core.simulator.catalogue import SPECS, TWIN_SPECS
from lo_core.simulator.source import SimulationSpec

#: ``\definecolor{colorK}{HTML}{...}`` of the paper, K = 0..9
PAPER_COLOURS = ("#0173b2", "#de8f05", "#029e73", "#d55e00", "#cc78bc",
                 "#ca9161", "#fbafe4", "#949494", "#ece133", "#56b4e9")
#: Table I: dataset -> its colour
DATASET_COLOURS: dict[str, str] = dict(zip(DATASETS, PAPER_COLOURS))
#: sequences of no paper dataset (folders, bags): the paper's grey, which no dataset uses
OTHER_COLOUR = PAPER_COLOURS[7]
#: the catalogue datasets whose sequences are simulator twins
SYNTHETIC_DATASETS = ("synthetic", "synthetic_short", "synthetic_ideal", "synthetic_ideal_short")


@cache
def _twins() -> dict[str, SimulationSpec]:
    return {spec.name: spec for spec in TWIN_SPECS}


def twin_spec(sequence: str) -> SimulationSpec | None:
    """The simulation behind ``synthetic*/<name>`` (any route), or for a public sequence the twin of its dataset."""
    dataset, _, name = sequence.partition("/")
    if dataset in SYNTHETIC_DATASETS:
        return _twins().get(name)
    return next((spec for spec in SPECS if spec.twin_of == dataset), None)


def paper_dataset(sequence: str, dataset: str) -> str | None:
    """The Table I dataset a sequence belongs to or is the twin of; None for any other source."""
    if dataset in DATASETS:
        return dataset
    if dataset in SYNTHETIC_DATASETS:
        spec = twin_spec(sequence)
        return spec.twin_of if spec is not None and spec.twin_of in DATASETS else None
    return None


def dataset_colour(sequence: str, dataset: str) -> str:
    """The colour a sequence's dots and lines take, as ``#rrggbb``."""
    return DATASET_COLOURS.get(paper_dataset(sequence, dataset) or "", OTHER_COLOUR)


def dataset_group(sequence: str, dataset: str) -> str:
    """What per-dataset medians group by: the real dataset, ``<dataset> twin`` for a synthetic
    twin (twins are never pooled with real data), else the source's own dataset name."""
    real = paper_dataset(sequence, dataset)
    if real is None:
        return dataset
    return real if dataset == real else f"{real} twin"


def group_title(group: str) -> str:
    """A legend label for a :func:`dataset_group`: the paper's name of the dataset."""
    real, twin, _ = group.partition(" twin")
    definition = DATASETS.get(real)
    if definition is None:
        return group
    return f"{definition.title} twin" if twin else definition.title


def group_colour(group: str) -> str:
    return DATASET_COLOURS.get(group.partition(" twin")[0], OTHER_COLOUR)


def group_order(group: str) -> tuple[int, str]:
    """Sort key: Table I order, then everything else by name."""
    real = group.partition(" twin")[0]
    names = list(DATASETS)
    return (names.index(real), group) if real in DATASETS else (len(names), group)
