"""sd_notify: messages arrive on a socket the test binds, as systemd's would."""

import os
import socket
import uuid

import pytest

from gripperd.sdnotify import Notifier


@pytest.fixture
def notify_socket(tmp_path):
    """A bound AF_UNIX datagram socket at a path, like systemd's /run/systemd/notify."""
    path = tmp_path / "notify"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    s.settimeout(1.0)
    yield str(path), s
    s.close()


@pytest.fixture
def abstract_socket():
    name = f"gripperd-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(1.0)
    yield "@" + name, s
    s.close()


def recv(s: socket.socket) -> str:
    return s.recv(4096).decode()


def test_messages_arrive_on_a_path_socket(notify_socket):
    path, s = notify_socket
    n = Notifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready()
    assert recv(s) == "READY=1"
    assert n.status("GRIP 10.0 uN, 0 late ticks")
    assert recv(s) == "STATUS=GRIP 10.0 uN, 0 late ticks"
    assert n.watchdog()
    assert recv(s) == "WATCHDOG=1"
    assert n.stopping()
    assert recv(s) == "STOPPING=1"
    assert (n.sent, n.errors, n.last_error) == (4, 0, None)
    n.close()
    assert not n.enabled and not n.ready()


def test_ready_and_stopping_carry_a_status_in_the_same_datagram(notify_socket):
    path, s = notify_socket
    with Notifier.from_env({"NOTIFY_SOCKET": path}) as n:
        n.ready("running: IDLE")
        assert recv(s) == "READY=1\nSTATUS=running: IDLE"
        n.stopping("ramping down")
        assert recv(s) == "STOPPING=1\nSTATUS=ramping down"


def test_a_status_cannot_inject_another_assignment(notify_socket):
    path, s = notify_socket
    with Notifier.from_env({"NOTIFY_SOCKET": path}) as n:
        n.status("fault\nREADY=1")
        assert recv(s) == "STATUS=fault READY=1"


def test_abstract_socket_name(abstract_socket):
    name, s = abstract_socket
    with Notifier.from_env({"NOTIFY_SOCKET": name}) as n:
        assert n.address == b"\0" + name[1:].encode()
        assert n.ready() and n.watchdog()
        assert recv(s) == "READY=1"
        assert recv(s) == "WATCHDOG=1"


def test_unset_socket_does_nothing_at_all(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    created = []
    real_socket = socket.socket
    monkeypatch.setattr(socket, "socket", lambda *a, **k: created.append(a) or real_socket(*a, **k))
    n = Notifier.from_env()
    assert not n.enabled
    assert not any((n.ready("x"), n.status("x"), n.watchdog(), n.stopping(),
                    n.watchdog_if_due(10**12)))
    assert created == []
    assert (n.sent, n.errors, n.last_error) == (0, 0, None)


def test_send_failure_is_counted_not_raised(tmp_path):
    n = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert n.enabled
    assert n.ready() is False
    assert n.watchdog() is False
    assert n.errors == 2 and n.sent == 0
    assert "FileNotFoundError" in n.last_error or "ConnectionRefused" in n.last_error


def test_full_receiver_queue_does_not_block(notify_socket):
    path, s = notify_socket
    with Notifier.from_env({"NOTIFY_SOCKET": path}) as n:
        for _ in range(10000):  # never read: the queue fills, sends fail with EAGAIN
            n.watchdog()
        assert n.errors > 0 and n.sent > 0
        assert n.sent + n.errors == 10000
        assert "BlockingIOError" in n.last_error


def test_unusable_socket_value_is_reported(monkeypatch):
    for value in ("relative/path", "@", "vsock:2:1234"):
        n = Notifier.from_env({"NOTIFY_SOCKET": value})
        assert not n.enabled and not n.ready()
        assert n.errors == 1 and value in n.last_error


def test_unset_removes_the_variables_from_the_environment(monkeypatch, notify_socket):
    path, s = notify_socket
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    n = Notifier.from_env(unset=True)
    assert n.enabled and n.watchdog_interval_s() == 2.0
    assert not {"NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"} & set(os.environ)
    n.ready()
    assert recv(s) == "READY=1"
    n.close()


@pytest.mark.parametrize(("env", "interval"), [
    ({"WATCHDOG_USEC": "2000000"}, 2.0),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4242"}, 2.0),  # pid given as 4242 below
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4243"}, None),  # meant for another process
    ({"WATCHDOG_USEC": "500000"}, 0.5),
    ({"WATCHDOG_USEC": "0"}, None),
    ({"WATCHDOG_USEC": "-5"}, None),
    ({"WATCHDOG_USEC": "2s"}, None),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "x"}, None),
    ({}, None),
])
def test_watchdog_interval(env, interval):
    n = Notifier.from_env(env, pid=4242)
    assert n.watchdog_interval_s() == interval
    assert n.watchdog_period_s() == (None if interval is None else interval / 2)


def test_watchdog_pid_defaults_to_this_process():
    env = {"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())}
    assert Notifier.from_env(env).watchdog_interval_s() == 1.0


def test_watchdog_if_due_pings_every_half_interval(notify_socket):
    path, s = notify_socket
    with Notifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}) as n:
        t0 = 5_000_000_000
        pings = [t for t in range(t0, t0 + 3_000_000_001, 100_000_000) if n.watchdog_if_due(t)]
        assert pings == [t0, t0 + 1_000_000_000, t0 + 2_000_000_000, t0 + 3_000_000_000]
        assert [recv(s) for _ in pings] == ["WATCHDOG=1"] * 4
    without = Notifier.from_env({"NOTIFY_SOCKET": path})  # no WatchdogSec: never due
    assert not without.watchdog_if_due(t0) and without.sent == 0
    without.close()
