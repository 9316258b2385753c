"""``python -m hamron.train.sweep_child PARENT_PID ARGS...``: ``hamron ARGS...`` run by a sweep's
Ray task (:mod:`hamron.train.sweep`), in a process that dies with the task's Ray worker.

It is the ``hamron`` command itself (:func:`hamron.cli.main`, in this process), so a run behaves
as one started from a shell: its signals, threads, progress file and error handling are the
same. Two things of the Ray worker it is started from are undone first: Ray's workers block
SIGINT, and a child inherits the blocked set, so ``hamron train`` would never see the SIGINT that
stops it with a checkpoint; and the kernel is asked to kill this process when the worker dies
(``PR_SET_PDEATHSIG``, as the data-parallel workers do), so a dead worker leaves no training
behind it, only the run's last checkpoint for the retried task to resume from.
"""

from __future__ import annotations

import os
import signal
import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parent = int(argv[0])
    signal.pthread_sigmask(signal.SIG_SETMASK, set())
    from hamron.train.workers import die_with_parent

    die_with_parent()
    if os.getppid() != parent:  # the worker died before the kernel was asked to follow it
        print(
            f"hamron sweep: the Ray worker (pid {parent}) that started this run has gone; not training", file=sys.stderr
        )
        return 1
    from hamron.cli import main as hamron_main

    return hamron_main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
