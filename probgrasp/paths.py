"""Where probgrasp finds its files: the shipped assets and the user's models directory.

* Shipped assets (the hand URDF, the shipped objects' checkpoints and training data) live once,
  in ``models/`` at the top of the repository. An installed wheel carries them as the data
  package ``probgrasp._models`` (``pyproject.toml`` maps ``models/`` onto it); a source checkout
  or an editable install reads ``models/`` itself.
* Models a user trains go to a models directory that is never inside site-packages: the
  ``models_dir`` argument (``--models-dir`` on the command line), else ``$PROBGRASP_MODELS_DIR``,
  else ``$XDG_DATA_HOME/probgrasp/models`` (``~/.local/share/probgrasp/models``). Reading looks
  there first and falls back to the shipped models.
"""

from __future__ import annotations

import importlib.util
import os
import sysconfig
from functools import lru_cache
from pathlib import Path

ENV_VAR = "PROBGRASP_MODELS_DIR"
ASSETS_PACKAGE = "probgrasp._models"


@lru_cache(maxsize=1)
def shipped_models_dir() -> Path:
    """The directory holding the shipped assets (``hand/bh8.urdf``, ``<object>/models.pt``)."""
    spec = importlib.util.find_spec(ASSETS_PACKAGE)  # an installed wheel
    if spec is not None and spec.submodule_search_locations:
        for location in spec.submodule_search_locations:
            if (Path(location) / "hand").is_dir():
                return Path(location)
    # A source checkout; also an editable install, whose import finder cannot map a package
    # without __init__.py onto models/.
    checkout = Path(__file__).resolve().parents[1] / "models"
    if (checkout / "hand").is_dir():
        return checkout
    raise FileNotFoundError(f"probgrasp's shipped assets are missing: neither the package {ASSETS_PACKAGE} nor {checkout} "
                            f"holds hand/; reinstall probgrasp")


def _site_packages() -> list[Path]:
    paths = sysconfig.get_paths()
    return [Path(paths[k]).resolve() for k in ("purelib", "platlib") if k in paths]


def user_models_dir(models_dir=None) -> Path:
    """The directory user models are read from first and written to: ``models_dir``, else
    ``$PROBGRASP_MODELS_DIR``, else ``$XDG_DATA_HOME/probgrasp/models``. A directory inside
    site-packages or an existing file is refused (``ValueError``)."""
    if models_dir is not None and not isinstance(models_dir, (str, os.PathLike)):
        raise TypeError(f"models_dir must be a path, got {type(models_dir).__name__}")
    chosen = models_dir or os.environ.get(ENV_VAR)
    if chosen:
        path = Path(chosen).expanduser()
    else:
        path = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share") / "probgrasp" / "models"
    path = path.resolve()
    if path.exists() and not path.is_dir():
        raise ValueError(f"models_dir {path} is a file, not a directory")
    for site in _site_packages():
        if path == site or site in path.parents:
            raise ValueError(f"models_dir {path} is inside site-packages ({site}): user models must live elsewhere "
                             f"(pass models_dir / --models-dir or set {ENV_VAR})")
    return path


def search_dirs(models_dir=None) -> list[Path]:
    """The directories a model or object is looked up in, in order: the user's, then the shipped one."""
    return [user_models_dir(models_dir), shipped_models_dir()]
