"""Data files of the solver, read-only; loaded through :mod:`importlib.resources`.

They are read from the package itself, so they work from a Blender extension zip too.
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib.resources import files
from typing import Any

SPINE_RANGES = "spine_ranges.toml"
BODY_LIMITS = "body_limits.toml"


@cache
def _text(name: str) -> str:
    return files(__package__).joinpath(name).read_text(encoding="utf-8")


def load_spine_ranges() -> dict[str, Any]:
    """A fresh copy of ``spine_ranges.toml`` (spine ranges, coupling, anthropometry).

    Each call returns a new dict, so callers may edit it (e.g. to study a changed range) and
    pass it to the model builders.
    """
    return tomllib.loads(_text(SPINE_RANGES))


def load_body_limits() -> dict[str, Any]:
    """A fresh copy of ``body_limits.toml``: the limb limits the solver enforces (``limits``)
    and the published normal ranges they come from (``normal``, ``sources``)."""
    return tomllib.loads(_text(BODY_LIMITS))
