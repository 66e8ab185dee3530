"""The checkout's folders that the package reads, and the build cache it writes to."""
from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ROBOTS_DIR = REPO_ROOT / "robots"
GENERATED = REPO_ROOT / "generated"
CSRC = REPO_ROOT / "csrc"
EXPERIMENTS = REPO_ROOT / "experiments"


def cache_dir() -> Path:
    """Where compiled extensions, cached models and generated code of outside specs go
    (PYADAPT_CACHE, default build/native in the checkout)."""
    return Path(os.environ.get("PYADAPT_CACHE", REPO_ROOT / "build" / "native"))
