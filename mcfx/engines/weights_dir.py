"""Where installed checkpoints live, and their official file names.

Kept apart from `checkpoints` (loading and verification) so that asking "is a checkpoint installed?"
does not import torch: a run of the weight-free engine would otherwise pay ~1.5 s for nothing.

Cache: ``$MCFX_HOME/weights`` or ``~/.cache/mcfx/weights``; every function takes ``weights_dir`` to
override both.
"""

from __future__ import annotations

import os
from pathlib import Path

# The released files, by input channels: 3 (I), 6 (IDCM) or 7 (IDCMK).
OFFICIAL_NAMES = {n: f"best_depth_Ours_Bilinear_inc_{n}_net_G.pth" for n in (3, 6, 7)}


def official_name(num_input: int) -> str:
    """Official file name of the checkpoint for 3, 6 or 7 input channels."""
    if num_input not in OFFICIAL_NAMES:
        raise ValueError(f"no official checkpoint for {num_input} input channels")
    return OFFICIAL_NAMES[num_input]


def default_weights_dir() -> Path:
    """``$MCFX_HOME/weights`` when MCFX_HOME is set, else ``~/.cache/mcfx/weights``."""
    home = os.environ.get("MCFX_HOME")
    base = Path(home).expanduser() if home else Path.home() / ".cache" / "mcfx"
    return base / "weights"


def resolve_weights_dir(weights_dir: str | os.PathLike | None = None) -> Path:
    """`weights_dir` if given, else ``default_weights_dir()``."""
    return Path(weights_dir).expanduser() if weights_dir is not None else default_weights_dir()


def find_installed(num_input: int, weights_dir: str | os.PathLike | None = None) -> Path | None:
    """Path of the installed checkpoint for ``num_input`` channels, or None."""
    path = resolve_weights_dir(weights_dir) / official_name(num_input)
    return path if path.is_file() else None
