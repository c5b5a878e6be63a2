"""The CPU wake-up latency request (runtime/pm_qos.py) and its config keys."""
from __future__ import annotations

import logging
import os
import struct

import pytest

from colpred_daemon.config.mission import RuntimeConfig
from colpred_daemon.runtime.pm_qos import DEVICE, hold_cpu_latency, request_cpu_latency


def test_request_writes_a_native_int32_and_holds_the_file_until_closed(tmp_path):
    f = tmp_path / "qos"
    f.write_bytes(b"")
    req, why = request_cpu_latency(25, f)
    assert req.held and why == ""
    assert struct.unpack("i", f.read_bytes()) == (25,)
    fd = req._fd
    os.fstat(fd)  # open while held
    with req:
        pass
    assert not req.held
    with pytest.raises(OSError):
        os.fstat(fd)
    req.close()  # twice is harmless


def test_unavailable_request_is_a_warning_not_an_error(tmp_path, caplog):
    missing = tmp_path / "no_such_device"
    req, why = request_cpu_latency(0, missing)
    assert not req.held and str(missing) in why
    with caplog.at_level(logging.WARNING, logger="colpred.runtime"):
        req = hold_cpu_latency(True, 0, missing)
    assert not req.held
    assert "cpu_latency_unavailable" in caplog.text and "99-colpred-cpu-latency.rules" in caplog.text
    off = hold_cpu_latency(False, 0, missing)  # switched off: not even tried
    assert not off.held
    with pytest.raises(ValueError, match="cpu latency"):
        request_cpu_latency(-1, missing)


def test_config_bounds():
    RuntimeConfig(cpu_latency_us=0).validate()
    with pytest.raises(ValueError, match="cpu_latency_us"):
        RuntimeConfig(cpu_latency_us=-5).validate()
    with pytest.raises(ValueError, match="cpu_latency_us"):
        RuntimeConfig(cpu_latency_us=200_000).validate()


@pytest.mark.skipif(not (DEVICE.exists() and os.access(DEVICE, os.W_OK | os.R_OK)),
                    reason="needs a writable /dev/cpu_dma_latency (root or the udev rule)")
def test_the_kernel_keeps_the_request_while_held_and_drops_it_after():
    def current() -> int:
        fd = os.open(DEVICE, os.O_RDONLY)
        try:
            return struct.unpack("i", os.read(fd, 4))[0]
        finally:
            os.close(fd)

    before = current()
    with hold_cpu_latency(True, 3) as req:
        assert req.held
        assert current() <= 3
    assert current() == before
