"""The bench's TOML spec files (suites, robustness specs): a user's file, or one shipped by name."""
from __future__ import annotations

import tomllib
from pathlib import Path

from scenes.errors import ConfigError

__all__ = ["shipped", "read_spec"]


def shipped(directory: Path) -> list[str]:
    """The names of the specs shipped in ``directory`` (its ``*.toml`` files' stems)."""
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def read_spec(path_or_name: str | Path, directory: Path, what: str) -> tuple[dict, Path]:
    """The parsed file ``path_or_name``, or the shipped spec of that name in ``directory``,
    and its path; a missing file or bad TOML is refused naming ``what`` and the file."""
    p = Path(path_or_name)
    if not p.is_file():
        if p.suffix == "" and str(path_or_name) in shipped(directory):
            p = Path(directory) / f"{path_or_name}.toml"
        else:
            raise ConfigError(what, str(path_or_name),
                              f"no such file (shipped: {', '.join(shipped(directory))})")
    try:
        return tomllib.loads(p.read_text()), p
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(what, str(p), f"invalid TOML: {exc}") from exc
