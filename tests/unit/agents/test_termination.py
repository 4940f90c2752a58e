"""A robot's termination is never an ordinary exception (issue 12, finding 3): a SIGTERM that
lands in a request handler ends the robot (its `finally` finishes the logs) instead of being
answered as an `internal` error, and it never cuts a log write in half."""

from __future__ import annotations

import signal
import sys
import time

import pytest

import recordings.ledger
from agents import run as robot_run
from agents.fuzzing import InboxBus
from protocol import keys
from protocol import messages as m
from protocol.envelope import encode
from recordings.ledger import Ledger


def test_terminated_is_not_an_exception():
    assert issubclass(robot_run.Terminated, BaseException)
    assert not issubclass(robot_run.Terminated, Exception)


def test_termination_in_a_handler_is_not_answered_as_an_error(tmp_path):
    bus = InboxBus("r1", "teacher1", Ledger("teacher1", "r1", tmp_path))

    def handler(env, body):
        raise robot_run.Terminated("SIGTERM")  # the signal arrived while handling

    bus.serve(keys.CONTROL, handler, {m.SHUTDOWN})
    payload = encode(m.Shutdown(reason="x"), run="r1", src="supervisor", dst="teacher1", seq=0,
                     stage=0, t=0)
    with pytest.raises(robot_run.Terminated):
        bus.deliver(keys.CONTROL, payload)
    bus.close()


def _in_ledger_code(handler) -> None:
    """Call the signal handler as if the signal had arrived inside recordings/ledger.py."""
    code = compile("handler(signal.SIGTERM, sys._getframe())", recordings.ledger.__file__, "exec")
    exec(code, {"handler": handler, "signal": signal, "sys": sys})


def test_a_signal_during_a_log_write_is_deferred_then_raised():
    handler = robot_run._Termination()
    old = signal.signal(signal.SIGALRM, handler)
    try:
        _in_ledger_code(handler)  # deferred: no exception inside the log writer
        assert handler.signal_name == "SIGTERM" and not handler.raised
        with pytest.raises(robot_run.Terminated, match="SIGTERM"):
            deadline = time.monotonic() + 2
            while time.monotonic() < deadline:  # the re-check fires 5 ms later, out here
                time.sleep(0.01)
        assert handler.raised
        handler(signal.SIGTERM, sys._getframe())  # a second signal is ignored
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
