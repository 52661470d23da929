"""simlink's stop signals: one that lands in a finalizer (and is dropped there) still stops the run."""

from __future__ import annotations

import signal
import sys

import pytest

from simlink.cli import _StopSignals, _Terminated


def test_a_signal_dropped_in_a_finalizer_is_raised_again_by_the_check(monkeypatch: pytest.MonkeyPatch) -> None:
    signals = _StopSignals()
    dropped: list[BaseException] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: dropped.append(u.exc_value))

    class Finalized:
        def __del__(self) -> None:
            signals.handler(signal.SIGINT, None)  # where Python may run the handler: inside a finalizer

    obj = Finalized()
    del obj  # the KeyboardInterrupt raised in __del__ goes to the unraisable hook, not to the caller
    assert len(dropped) == 1 and isinstance(dropped[0], KeyboardInterrupt)
    assert signals.received == signal.SIGINT
    with pytest.raises(KeyboardInterrupt):
        signals.check()  # the run loop's abort check


def test_the_first_signal_decides_and_no_signal_means_no_stop() -> None:
    signals = _StopSignals()
    signals.check()  # nothing received: returns
    with pytest.raises(_Terminated):
        signals.handler(signal.SIGTERM, None)
    with pytest.raises(_Terminated):
        signals.handler(signal.SIGINT, None)  # a later Ctrl-C does not change how the run ends
    assert signals.received == signal.SIGTERM
