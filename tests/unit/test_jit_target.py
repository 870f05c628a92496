"""jit_target's collector hold: paused over a start-up, frozen and running again after; a
collector the caller had turned off stays off; numpy's import leaves the environment as given."""

from __future__ import annotations

import gc
import os

import pytest

from quadsto_sitl import jit_target


@pytest.fixture
def collector():
    was = gc.isenabled()
    yield
    gc.unfreeze()
    (gc.enable if was else gc.disable)()


def test_hold_then_release_freezes_and_runs_again(collector):
    gc.enable()
    gc.unfreeze()
    jit_target.hold_gc()
    assert not gc.isenabled()
    jit_target.release_gc()
    assert gc.isenabled() and gc.get_freeze_count() > 0
    jit_target.release_gc()  # a second release changes nothing
    assert gc.isenabled()


def test_a_collector_turned_off_by_the_caller_stays_off(collector):
    gc.disable()
    gc.unfreeze()
    jit_target.hold_gc()
    jit_target.release_gc()
    assert not gc.isenabled() and gc.get_freeze_count() == 0


def test_release_without_hold_is_nothing(collector):
    gc.enable()
    gc.unfreeze()
    jit_target.release_gc()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_import_numpy_once_imported_or_thread_count_set_changes_nothing(monkeypatch):
    import numpy  # noqa: F401  (already imported in the test process)
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert jit_target.import_numpy() is False
    assert "OPENBLAS_NUM_THREADS" not in os.environ
