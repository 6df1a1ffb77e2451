"""The source fingerprint that keys the study cache and the restart checkpoints."""

from __future__ import annotations

import shutil

from rfasim import provenance


def test_fingerprint_follows_every_source_byte(tmp_path):
    copy = tmp_path / "rfasim"
    shutil.copytree(provenance.PACKAGE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert provenance.fingerprint_of(copy) == provenance.source_fingerprint()
    solver = copy / "physics" / "bioheat.py"
    solver.write_text(solver.read_text() + "\n# a changed solver\n")
    changed = provenance.fingerprint_of(copy)
    assert changed != provenance.source_fingerprint()
    (copy / "physics" / "bioheat.py").rename(copy / "physics" / "heat.py")  # same bytes, another file
    assert provenance.fingerprint_of(copy) not in (changed, provenance.source_fingerprint())


def test_fingerprint_ignores_what_is_not_source(tmp_path):
    copy = tmp_path / "rfasim"
    shutil.copytree(provenance.PACKAGE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "notes.txt").write_text("not code\n")
    (copy / "__pycache__").mkdir(exist_ok=True)
    (copy / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"\0")
    assert provenance.fingerprint_of(copy) == provenance.source_fingerprint()
