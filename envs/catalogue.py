"""The catalogue of parts and boards, kept as data in `catalogue/*.yaml`.

`get_part` / `get_board` accept a catalogue name, a spec object, a mapping, or a path to a YAML
file holding one spec; unknown names raise a ValueError that lists the known ones.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from importlib import resources
from typing import Any

import yaml

from peginsert.envs.specs import BoardSpec, PartSpec


@functools.cache
def _load(filename: str) -> dict[str, dict[str, Any]]:
    text = resources.files("peginsert.envs").joinpath("catalogue", filename).read_text()
    return yaml.safe_load(text)


def part_names() -> list[str]:
    return list(_load("parts.yaml"))


def board_names() -> list[str]:
    return list(_load("boards.yaml"))


def catalogue_order(name) -> tuple[str, int]:
    """Sort key of catalogue-style names: ``part2`` before ``part10``."""
    text = str(name)
    stem = text.rstrip("0123456789")
    return stem, int("0" + text[len(stem):])


def _resolve(value, cls, catalogue: str, names):
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return cls.from_dict(value)
    if isinstance(value, (str, os.PathLike)) and str(value).endswith((".yaml", ".yml")):
        with open(value) as f:
            data = yaml.safe_load(f)
        return cls.from_dict(data, name=os.path.splitext(os.path.basename(str(value)))[0])
    if isinstance(value, str):
        entries = _load(catalogue)
        if value not in entries:
            kind = cls.__name__.removesuffix("Spec").lower()
            raise ValueError(f"unknown {kind} {value!r}; known: {names()} (or pass a {cls.__name__} / YAML file)")
        return cls.from_dict(entries[value], name=value)
    raise TypeError(f"expected a name, mapping, YAML path or {cls.__name__}, got {type(value).__name__}")


def get_part(part: str | PartSpec | Mapping) -> PartSpec:
    return _resolve(part, PartSpec, "parts.yaml", part_names)


def get_board(board: str | BoardSpec | Mapping) -> BoardSpec:
    return _resolve(board, BoardSpec, "boards.yaml", board_names)
