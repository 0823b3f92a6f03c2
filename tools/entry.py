"""The ``etv-hil`` executable: signals are handled from the first instruction to the last.

The command line's modules take seconds to import (numpy, scipy, cantools, python-can): a Ctrl-C
then gave a KeyboardInterrupt traceback, a SIGTERM a death by signal. Here a signal during the
imports is one line and the shell's status for it (128 + its number), as during a run; and one
that comes after the command's own handlers are gone (a second SIGTERM while it stops) still ends
in that status, not in a death by the signal's default action (rc -15).

A node's process (``NODE_COMMANDS``) is set up before its first import (``_as_a_node``); any
other command that names no MF4 on its command line loads no MF4 writer (``_without_mf4``).
"""

from __future__ import annotations

import os
import signal
import sys

NODE_COMMANDS = frozenset({"ecu", "plant", "hub"})
"""The commands whose process is one node on the bus, as ``tools.runs.processes`` starts them."""
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""The variables that numpy's and scipy's BLAS read, once, when they load."""
HIDDEN_WITHOUT_MF4 = ("asammdf",)
"""Optional packages python-can imports with ``import can`` when installed and that only an MF4
log uses: hidden from a node, and from any command whose command line names no MF4."""


def _as_a_node() -> None:
    """What a node's process needs before its first import, so that it is on the bus sooner.

    * BLAS on one thread (unless the user's environment says otherwise): a node's matrices have 2 to
      6 rows (its calibration's checks, ``ecu.calibration``), and waking OpenBLAS's threads costs
      more than the work: a 3x3 ``scipy.linalg.expm`` took 12 ms instead of 0.03 ms on 2 cores at
      load 4, which made most of the ECU's checks' 0.2 s. A node's spinning BLAS threads would also
      take cores from the other nodes of the loop. The numbers are those of one thread's BLAS.
    * No MF4 in python-can: ``import can`` imports ``can.io.mf4``, which imports asammdf (pandas,
      pyarrow: 1.8 s) whenever the ``mf4`` extra is installed. A node writes no log file (the bench
      does, in the process that started the nodes), so to a node asammdf is not installed.
    """
    for name in BLAS_THREADS:
        os.environ.setdefault(name, "1")
    _without_mf4()


def _without_mf4() -> None:
    """python-can's MF4 module finds asammdf not installed: ``import asammdf`` fails."""
    for name in HIDDEN_WITHOUT_MF4:
        sys.modules.setdefault(name, None)  # type: ignore[arg-type] # None: "import asammdf" fails


def _names_mf4(arguments: list[str]) -> bool:
    """An MF4 is the only file a command writes or reads through asammdf (``--log can.mf4``,
    ``--log mf4``, in any case): a command line that names none has no use for it, and ``import
    can`` then saves its 1-2 s (a false alarm, an MF4 in a folder's name, only costs them)."""
    return any("mf4" in argument.lower() for argument in arguments)


class _Interrupted(BaseException):
    def __init__(self, signum: int) -> None:
        self.signum = signum


def _early(signum: int, _frame: object) -> None:
    raise _Interrupted(signum)


def main() -> int:
    caught = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, _early) for s in caught}
    if sys.argv[1:2] and sys.argv[1] in NODE_COMMANDS:
        _as_a_node()
    elif not _names_mf4(sys.argv[1:]):
        _without_mf4()
    try:
        from etv_hil.tools.cli import parse_arguments, run_command

        args = parse_arguments()  # imports the command's modules
    except (_Interrupted, KeyboardInterrupt) as exc:
        signum = exc.signum if isinstance(exc, _Interrupted) else signal.SIGINT
        print(f"etv-hil: interrupted by {signal.Signals(signum).name}", file=sys.stderr)
        return 128 + signum
    try:
        # the command's handlers replace these while it runs and give them back after
        return run_command(args)
    except _Interrupted as exc:
        return 128 + exc.signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == "__main__":
    sys.exit(main())
