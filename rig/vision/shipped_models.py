"""The models shipped with vlp-rig and the `builtin:NAME` values that name them.

models/ is package data: a wheel installs a copy as rig/_models, in a source checkout rig/_models
is a link to models/. A model value is a path to an ONNX file or `builtin:NAME` for
models/NAME.onnx. Below both the classifier and the choice of locator, so each can name a
shipped model.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from rig.errors import ConfigError

BUILTIN_PREFIX = "builtin:"
MODELS_DIR = Path(str(files("rig") / "_models"))


def resolve_model(value: str, base_dir: Path | None = None) -> Path:
    """The file a model value names: `builtin:NAME` (models/NAME.onnx) or a path, relative to
    `base_dir` (a config file's folder) when given, else to the working directory."""
    if value.startswith(BUILTIN_PREFIX):
        name = value[len(BUILTIN_PREFIX):]
        path = MODELS_DIR / f"{name}.onnx"
        if not path.is_file():
            shipped = sorted(p.stem for p in MODELS_DIR.glob("*.onnx")) if MODELS_DIR.is_dir() else []
            raise ConfigError(f"{value}: no shipped model {path.name} (shipped: {', '.join(shipped) or 'none'}; "
                              f"or give the file's path)")
        return path
    path = Path(value).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    return path
