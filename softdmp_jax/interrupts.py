"""Stopping a long sweep cleanly: Ctrl-C (SIGINT) and a scheduler's SIGTERM alike."""
from __future__ import annotations

import contextlib
import signal
import threading


class StopAfterChunk:
  """While active, the first SIGINT or SIGTERM only sets `requested`: the chunk running on
  the device finishes (it has donated its input state, so stopping inside it would lose the
  grid) and the training loop stops after it. A second signal raises KeyboardInterrupt,
  skipping the save: Python runs a signal handler only between bytecodes, so it too takes
  effect once the running chunk returns (a compiled chunk cannot be cut short). Outside the
  main thread, where Python cannot take signals, it does nothing."""

  def __init__(self, log=print):
    self.signals = (signal.SIGINT, signal.SIGTERM)
    self.log, self.requested, self._old = log, False, {}

  def _handle(self, signum, frame):
    if self.requested:
      raise KeyboardInterrupt
    self.requested = True
    self.log(f"  {signal.Signals(signum).name}: stopping after this chunk and saving it "
             "(again: stop without saving, also once this chunk returns)")

  def __enter__(self):
    if threading.current_thread() is threading.main_thread():
      self._old = {s: signal.signal(s, self._handle) for s in self.signals}
    return self

  def __exit__(self, *exc):
    for s, handler in self._old.items():
      signal.signal(s, handler)
    return False


@contextlib.contextmanager
def sigterm_as_ctrl_c():
  """While active, SIGTERM (a batch scheduler, `timeout`) raises KeyboardInterrupt as Ctrl-C
  does, so that a sweep stops the same way and keeps what it finished. A training loop's
  StopAfterChunk takes both signals over while it runs. Main thread only."""
  if threading.current_thread() is not threading.main_thread():
    yield
    return

  def stop(signum, frame):
    raise KeyboardInterrupt

  old = signal.signal(signal.SIGTERM, stop)
  try:
    yield
  finally:
    signal.signal(signal.SIGTERM, old)
