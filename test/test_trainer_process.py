"""The trainer process's interpreter starts with SIGINT ignored (a terminal's Ctrl-C reaches the
whole process group, also in the interpreter's first milliseconds)."""

import signal
import subprocess
import sys

from tadf_ros.model.trainer_process import interpreter_ignoring_sigint


def test_the_launcher_starts_this_python_with_sigint_ignored():
    shown = subprocess.run(
        [
            interpreter_ignoring_sigint(),
            '-c',
            'import signal, sys; print(signal.getsignal(signal.SIGINT) == signal.SIG_IGN, '
            'sys.prefix)',
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert shown.stdout.split() == ['True', sys.prefix]
    assert signal.getsignal(signal.SIGINT) != signal.SIG_IGN  # this process is left as it was
