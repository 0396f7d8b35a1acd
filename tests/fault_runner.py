"""Run `hopper-mjx` in this process and hit it with a signal at a chosen moment: the fault tests' way to
crash a real training process exactly where they want it crashed.

    python tests/fault_runner.py MOMENT hopper-mjx-arguments...

MOMENT is SIGNAL@iteration:K (while iteration K computes: its jitted call dispatched, not finished) or
SIGNAL@checkpoint:K (while checkpoint K is written: every file in orbax's temporary folder, before orbax
commits it by renaming the folder), with SIGNAL one of KILL, INT, TERM.
"""

from __future__ import annotations

import os
import signal
import sys

from orbax.checkpoint._src.path import atomicity

from hopper_mjx import cli, programs


def _patch_iteration(k: int, sig: signal.Signals) -> None:
    """Wrap the iteration program that training gets from the program store (whether or not it was
    stored: the store hands back the jitted function itself when there is no cache)."""
    store = programs.stored

    def stored(function, name, *args, **kwargs):
        program = store(function, name, *args, **kwargs)
        if name != "iteration":
            return program

        def iteration(state):
            out = program(state)
            if int(state.iteration) + 1 == k:
                os.kill(os.getpid(), sig)
            return out

        iteration.lower = program.lower  # training lowers and compiles it before the first call
        return iteration

    programs.stored = stored


def _patch_checkpoint(k: int, sig: signal.Signals) -> None:
    commit = atomicity.AtomicRenameTemporaryPath.finalize

    async def finalize(self) -> None:
        if self.get_final().name == str(k):
            os.kill(os.getpid(), sig)
        await commit(self)

    atomicity.AtomicRenameTemporaryPath.finalize = finalize


def main() -> int:
    moment, *argv = sys.argv[1:]
    name, where = moment.split("@")
    place, k = where.split(":")
    patch = {"iteration": _patch_iteration, "checkpoint": _patch_checkpoint}[place]
    patch(int(k), signal.Signals[f"SIG{name}"])
    return cli.main(argv)


if __name__ == "__main__":
    sys.exit(main())
