"""Process set-up shared by the entry points (train.py, baselines.py, experts.py): below all of
them, so imports run one way."""
import signal

_stop_asked = False  # set by the handler; also when the KeyboardInterrupt it raised was lost


def stop_on_sigterm():
    """`kill PID` (SIGTERM) stops a run like Ctrl-C: checkpoint first. Background jobs of a
    non-interactive shell ignore SIGINT, so SIGTERM is how they are stopped cleanly. Either
    signal also leaves a mark that `check_stop` reads: torch.compile swallows a
    KeyboardInterrupt raised while it compiles (seen: a SIGTERM 8 s into compiling PlaNet's
    rollout was lost, the run planned on), so loops call check_stop to honour it."""
    def handler(signum, frame):
        global _stop_asked
        _stop_asked = True
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, handler)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not where ignored
        signal.signal(signal.SIGINT, handler)


def check_stop():
    """Raise KeyboardInterrupt if SIGTERM or Ctrl-C came (its own KeyboardInterrupt may have been
    swallowed on the way). Cheap: call it once per step."""
    if _stop_asked:
        raise KeyboardInterrupt
