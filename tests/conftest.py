"""Shared pytest setup: offline Drake models, temporary caches, fixed seeds."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_SHARED_MODELS = REPO.parent / "shared" / "drake_models"

_tmp = tempfile.mkdtemp(prefix="manip_system_tests_")
os.environ.setdefault("XDG_CACHE_HOME", os.path.join(_tmp, "cache"))
os.environ.setdefault("MPLCONFIGDIR", os.path.join(_tmp, "mpl"))
if "MANIP_SYSTEM_DRAKE_MODELS" not in os.environ and _SHARED_MODELS.is_dir():
    os.environ["MANIP_SYSTEM_DRAKE_MODELS"] = str(_SHARED_MODELS)


@pytest.fixture
def repo_root() -> Path:
    return REPO
