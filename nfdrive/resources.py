"""Where nfdrive finds what it ships: the files of ``configs/`` (the default config, the other
configs, arenas, the drives' EDS, the range ring's DBC), installed as package data in
``nfdrive/configs/`` (in a checkout, the symbolic link to the top-level ``configs/``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["config_file"]


def config_file(name: str) -> Path:
    """The shipped file ``configs/<name>`` (``name`` may hold a folder: ``arenas/gap.toml``)."""
    return Path(str(resources.files("nfdrive") / "configs" / name))
