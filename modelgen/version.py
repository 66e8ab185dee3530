"""modelgen's version: stamped into every generated file's header (one place, imported by the
package and by the emitters without going through the package's __init__)."""

from functools import lru_cache

__version__ = "0.1.0"


@lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 of modelgen's own sources (read once per process): a cache of anything derived
    from a spec is keyed by it, so a change of the generator invalidates the cache."""
    import hashlib
    from pathlib import Path
    digest = hashlib.sha256()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    return digest.hexdigest()
