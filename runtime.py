"""Process set-up shared by the entry points (train.py, baselines.py, experts.py): below all of
them, so imports run one way."""
import signal


def stop_on_sigterm():
    """`kill PID` (SIGTERM) stops a run like Ctrl-C: checkpoint first. Background jobs of a
    non-interactive shell ignore SIGINT, so SIGTERM is how they are stopped cleanly."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, handler)
