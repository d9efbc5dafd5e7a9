"""The bus vcan-vm's tests of python-can and the kernel run on: vcan0, where the runner itself
finds it usable (:func:`vcanvm.runner.host_vcan_usable`, as it does before running a command on
the host); elsewhere they are skipped, to be run through tools/vcan-vm."""

from __future__ import annotations

import functools

import pytest

from vcanvm.runner import host_vcan_usable

VCAN_CHANNEL = "vcan0"


@functools.cache
def _usable() -> bool:
    return host_vcan_usable()


@pytest.fixture
def vcan_channel() -> str:
    """vcan0, or a skip where this kernel has none."""
    if not _usable():
        pytest.skip("no vcan0 here: run through tools/vcan-vm")
    return VCAN_CHANNEL
