"""The code fingerprint: follows every file of the package, stable otherwise."""

from __future__ import annotations

from motorbench.codebase import code_fingerprint, current_code_fingerprint


def test_the_code_fingerprint_follows_every_file_and_is_stable_otherwise(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "v.yaml").write_text("k: 1\n")
    before = code_fingerprint(tmp_path)
    assert code_fingerprint(tmp_path) == before and len(before) == 16
    (tmp_path / "data" / "v.yaml").write_text("k: 2\n")
    assert code_fingerprint(tmp_path) != before
    (tmp_path / "data" / "v.yaml").write_text("k: 1\n")
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "a.cpython.pyc").write_bytes(b"\0")
    assert code_fingerprint(tmp_path) == before  # compiled files are not the code
    assert current_code_fingerprint() == code_fingerprint() != before
