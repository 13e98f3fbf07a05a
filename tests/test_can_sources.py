"""The UDP JSON command source: only a valid datagram keeps a command alive."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from mpc4wis.can.sources import UdpJsonSource, parse_command
from mpc4wis.errors import ConfigurationError

ZERO = np.zeros(3)

GARBAGE = [
    b"not json",
    b"\xff\xfe",
    b"[0.3, 0, 0]",
    b"{}",
    b'{"vx": "0.3"}',
    b'{"vx": true}',
    b'{"vx": NaN}',
    b'{"vx": Infinity}',
    b'{"vx": 1e999}',
    b'{"vx": 0.3, "speed": 1}',
    b'{"v": [0.3, 0.0]}',
    b'{"v": [0.3, 0.0, 0.0], "vx": 0.3}',
    b'{"v": "0.3,0,0"}',
    b'{"stop": false}',
    b'{"stop": true, "vx": 0.3}',
]


@pytest.mark.parametrize("payload", GARBAGE)
def test_parse_command_refuses(payload: bytes) -> None:
    with pytest.raises(ValueError):
        parse_command(payload)


def test_parse_command_accepts() -> None:
    np.testing.assert_allclose(parse_command(b'{"vx": 0.3, "wz": -1}'), [0.3, 0.0, -1.0])
    np.testing.assert_allclose(parse_command(b'{"v": [0, 0.2, 0.1]}'), [0.0, 0.2, 0.1])
    assert parse_command(b'{"stop": true}') is None


@pytest.fixture
def source() -> Iterator[tuple[UdpJsonSource, socket.socket]]:
    src = UdpJsonSource("127.0.0.1", 0, timeout_s=0.5)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        yield src, tx
    finally:
        tx.close()
        src.close()


def _send(tx: socket.socket, src: UdpJsonSource, payload: bytes) -> None:
    tx.sendto(payload, src.address)
    time.sleep(0.005)  # loopback delivery; the source drains without blocking


def test_garbage_after_a_command_does_not_hold_it(
    source: tuple[UdpJsonSource, socket.socket],
) -> None:
    src, tx = source
    _send(tx, src, json.dumps({"vx": 0.3}).encode())
    np.testing.assert_allclose(src(0.0, ZERO, ZERO), [0.3, 0.0, 0.0])
    # Garbage every 50 ms, of every kind, for three seconds of run time.
    t = 0.0
    answers: list[tuple[float, np.ndarray]] = []
    for k in range(60):
        t = 0.05 * (k + 1)
        _send(tx, src, GARBAGE[k % len(GARBAGE)])
        answers.append((t, np.asarray(src(t, ZERO, ZERO))))
    held = [t for t, v in answers if np.any(v != 0)]
    assert held and max(held) <= src.timeout_s + 1e-9  # zero once the dead man expires
    assert all(np.all(v == 0) for t, v in answers if t > src.timeout_s)
    assert src.timeouts == 1 and src.received == 1 and src.malformed == 60
    assert src.last_malformed is not None
    assert src.stats() == {
        "received": 1,
        "malformed": 60,
        "last_malformed": src.last_malformed,
        "timeouts": 1,
    }
    # A valid datagram revives the command.
    _send(tx, src, json.dumps({"v": [0.0, 0.1, 0.0]}).encode())
    np.testing.assert_allclose(src(t + 0.05, ZERO, ZERO), [0.0, 0.1, 0.0])


def test_stop_is_valid_and_finishes(source: tuple[UdpJsonSource, socket.socket]) -> None:
    src, tx = source
    _send(tx, src, b'{"stop": true}')
    assert src(0.0, ZERO, ZERO) is None and src.received == 1


def test_binds_loopback_unless_another_address_is_named() -> None:
    src = UdpJsonSource()
    try:
        assert src.address[0] == "127.0.0.1"
    finally:
        src.close()
    for host in ("0.0.0.0", "10.1.2.3", "::"):
        with pytest.raises(ConfigurationError, match="--udp-host"):
            UdpJsonSource(host, 0)
    with pytest.raises(ConfigurationError, match="not an IP address"):
        UdpJsonSource("localhost", 0)


def test_a_named_address_is_bound_when_allowed() -> None:
    # In a network namespace of its own: the wildcard bind sees no interface of this host.
    if shutil.which("unshare") is None:
        pytest.skip("needs unshare(1) for a private network namespace")
    probe = (
        "from mpc4wis.can.sources import UdpJsonSource\n"
        "src = UdpJsonSource('0.0.0.0', 0, allow_remote=True)\n"
        "print(src.address[0]); src.close()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    try:
        out = subprocess.run(
            ["unshare", "-rn", sys.executable, "-c", probe],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
            check=True,
        )
    except subprocess.CalledProcessError as exc:
        if "unshare" in exc.stderr and "Traceback" not in exc.stderr:
            pytest.skip(f"no private network namespace here: {exc.stderr.strip()}")
        raise
    assert out.stdout.split() == ["0.0.0.0"]
