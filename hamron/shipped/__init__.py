"""What comes with hamron: the shipped scenarios and checkpoints, read-only package data.

They live in the repository's top-level ``scenarios/`` and ``checkpoints/`` folders, which
``pyproject.toml`` installs as the packages ``hamron.shipped.scenarios`` and
``hamron.shipped.checkpoints``; ``importlib.resources`` finds them the same way in a source
checkout, an editable install and an installed wheel. Each folder's ``__init__.py`` lists what is
shipped (``SHIPPED``), so a source checkout used as a workspace can hold a user's own files in
the same folder. Nothing writes here: what a user makes goes to a workspace
(:mod:`hamron.workspace`).
"""

from __future__ import annotations

import importlib
from importlib.resources import files
from pathlib import Path

SCENARIOS = "hamron.shipped.scenarios"
CHECKPOINTS = "hamron.shipped.checkpoints"


def package_dir(package: str) -> Path:
    """The folder of an installed data package (a real folder: hamron is not run from a zip)."""
    root = files(package)
    if not isinstance(root, Path):
        raise RuntimeError(f"{package} is not installed as a folder ({root!r}); install hamron unzipped")
    return root


def scenario_dir() -> Path:
    """The folder of the shipped scenarios (``NAME.json``)."""
    return package_dir(SCENARIOS)


def checkpoint_dir() -> Path:
    """The folder of the shipped checkpoints (``NAME/policy.pt`` with config and evaluation)."""
    return package_dir(CHECKPOINTS)


def scenario_names() -> tuple[str, ...]:
    """The shipped scenarios' names."""
    return tuple(importlib.import_module(SCENARIOS).SHIPPED)


def checkpoint_names() -> tuple[str, ...]:
    """The shipped checkpoints' names."""
    return tuple(importlib.import_module(CHECKPOINTS).SHIPPED)
