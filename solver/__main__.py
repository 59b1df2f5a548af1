"""``python -m solver``: the command line (cli.py), with the exit codes of an
interruption: Ctrl+C ends with 130 and SIGTERM with 143, without a traceback;
both unwind through the outputs' staging, so a file is written whole or not at
all (io/outputs.py)."""
import signal
import sys

#: exit status of a process ended by a signal: 128 + its number (what a shell reports)
SIGNAL_EXIT = 128


def _terminate(signum, frame):
    raise SystemExit(SIGNAL_EXIT + signum)


def run() -> int:
    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, _terminate)
    try:
        from .cli import main
        return main()
    except KeyboardInterrupt:
        print("interrupted: every output is as it was, or written whole", file=sys.stderr)
        return SIGNAL_EXIT + int(signal.SIGINT)


if __name__ == "__main__":
    sys.exit(run())
