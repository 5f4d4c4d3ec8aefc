"""Where the repository's own files live (no imports beyond the standard library)."""

from __future__ import annotations

from pathlib import Path

#: The repository root (the folder holding ``manip_system/`` and ``models/``).
REPO_ROOT = Path(__file__).resolve().parents[2]
#: Model files shipped with the repository: meshes, SDFormat, checkpoints.
MODELS_DIR = REPO_ROOT / "models"
#: The shipped pose-model checkpoints, ``{task}_{stage}.pt`` for each task and stage.
SHIPPED_CHECKPOINTS = MODELS_DIR / "checkpoints"
