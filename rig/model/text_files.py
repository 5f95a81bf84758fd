"""Reading the rig's text files (rig.toml, room TOML, camera YAML): one clear line when one is
not text, and TOML parsed with a limit on how deep its values nest.

Pure apart from the read itself; the model's loaders and the config loader share it so that a
binary, non-UTF-8 or non-regular file reads the same whichever of them it was given as.
"""

from __future__ import annotations

import stat
import tomllib
from pathlib import Path

from rig.errors import ConfigError


def read_text_file(path: str | Path, kind: str) -> str:
    """The UTF-8 text of a config, room or camera file; ConfigError in one line naming the file
    where it is missing, unreadable, not a regular file (a FIFO would block) or not text."""
    path = Path(path)
    try:
        if not stat.S_ISREG(path.stat().st_mode):
            raise ConfigError(f"{path}: not a regular file; a {kind} is a text file")
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {kind}: {exc.strerror or exc}") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file: byte 0x{data[exc.start]:02x} at offset {exc.start} "
                          f"is not UTF-8 (a {kind} is UTF-8 text)") from None
    if "\0" in text:
        raise ConfigError(f"{path}: not a text file: a NUL byte at offset {text.index(chr(0))} (a {kind} is UTF-8 text)")
    return text


MAX_TOML_DEPTH = 8        # a room file nests 3 deep ([[led]] -> table -> position_m), rig.toml 3


def parse_toml(text: str, source: str, max_depth: int = MAX_TOML_DEPTH) -> dict:
    """The TOML document in `text`; ConfigError in one line where it is not TOML or its values
    nest deeper than `max_depth` (arrays in arrays, tables in tables: the parser recurses, and a
    few kilobytes of brackets would otherwise end in a recursion traceback)."""
    too_deep = ConfigError(f"{source}: values nested more than {max_depth} deep (arrays or tables inside "
                           "one another); no rig file needs that")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise too_deep from None
    if nesting_depth(doc) > max_depth:
        raise too_deep
    return doc


def nesting_depth(value) -> int:
    """How deep lists and dicts nest in `value` (a scalar is 0), counted without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        deepest = max(deepest, depth + 1)
        stack.extend((child, depth + 1) for child in children)
    return deepest
