"""ScriptClient(0): the OS picks the port and the client holds it from the bind on (the
race-free way to give a sim a port to send to; a free_udp_port() picked before the bind can
be taken by another process of a parallel suite in between)."""

from __future__ import annotations

import errno
import socket

import pytest

from uam_offboard.sim.launch import ScriptClient


def test_a_client_on_port_zero_holds_the_port_the_os_picked():
    c = ScriptClient(0)
    try:
        assert 1024 <= c.port <= 65535
        assert c.port == c.sock.getsockname()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            with pytest.raises(OSError) as e:
                other.bind(("127.0.0.1", c.port))
            assert e.value.errno == errno.EADDRINUSE
    finally:
        c.close()
