"""What produced a result: the package version and a hash of its source, so that a cache (a
study's case folders, a run's restart checkpoint) can tell whether a result came from the code
that is running now."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import rfasim

PACKAGE_ROOT = Path(rfasim.__file__).parent


def fingerprint_of(root: Path) -> str:
    """sha256 over the version and every ``.py`` file under ``root`` (its path relative to
    ``root`` and its bytes, in sorted order)."""
    digest = hashlib.sha256(f"rfasim {rfasim.__version__}\n".encode())
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """The fingerprint of the installed package's source (computed once per process)."""
    return fingerprint_of(PACKAGE_ROOT)
