"""A C function compiled once, cached, and loaded with its types; without a usable library, None and a warning."""
from __future__ import annotations

import ctypes
import logging

import pytest

from common import native

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="no C compiler on this machine")

SOURCE = "int twice(int x) { return 2 * x; }\n"


def load(source: str = SOURCE, **kwargs):
    return native.c_function(source, "twice", stem="twice", flags=("-O2",), argtypes=[ctypes.c_int],
                             restype=ctypes.c_int, fallback="the caller keeps Python", **kwargs)


def test_the_function_is_compiled_once_and_typed(tmp_path, monkeypatch):
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path))
    assert load()(21) == 42
    libraries = list((tmp_path / "twice").glob("twice-*.so"))
    assert len(libraries) == 1
    stamp = libraries[0].stat().st_mtime_ns
    assert load()(-4) == -8
    assert libraries[0].stat().st_mtime_ns == stamp  # loaded from the cache, not compiled again


def test_a_damaged_library_or_an_unwritable_cache_gives_none_and_says_why(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path))
    source = SOURCE + "/* never loaded in this process */\n"  # a library once loaded stays mapped under its name
    library = native.shared_library(source, stem="twice", flags=("-O2",), directory=tmp_path / "twice")
    library.write_bytes(b"not a shared library")
    with caplog.at_level(logging.WARNING):
        assert load(source=source) is None
    assert "cannot load" in caplog.text and "the caller keeps Python" in caplog.text and "delete the file" in caplog.text
    caplog.clear()
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(native.CACHE_ENV, str(blocker))  # the cache's folder cannot be made under a file
    with caplog.at_level(logging.WARNING):
        assert load() is None
    assert "cannot compile" in caplog.text and native.CACHE_ENV in caplog.text
