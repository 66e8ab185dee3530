"""Write a folder completely or not at all (DESIGN section 2: no partial output)."""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path


def atomic_dir(target, fill):
    """Run fill(tmpdir) in a temporary sibling of `target` and move it into place (replacing an
    existing `target`) only when fill returns; on any error nothing is left behind. Returns
    fill's value."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        value = fill(tmp)
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
            os.rename(target, old / target.name)
            os.rename(tmp, target)
            shutil.rmtree(old)
        else:
            os.rename(tmp, target)
        return value
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
