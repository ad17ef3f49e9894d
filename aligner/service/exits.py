"""The exit codes of every ``aligner`` command: the one table (:data:`aligner.record.EXIT_CODES`)
as the CLI, the live service, ``--help`` and the README's table read it (a test checks
both against it).

A result's status decides its exit code; a run ended by a signal before its result is
``interrupted``, 130 for SIGINT (or the dashboard's ``q``) and 143 for SIGTERM (128 plus
the signal's number, as a shell reports a process a signal ended).
"""

from __future__ import annotations

import signal

from ..record import EXIT_CODES, EXIT_INTERNAL, STATUS_EXIT

EXIT_OK = STATUS_EXIT["aligned"]
EXIT_BAD_INPUT = STATUS_EXIT["bad_input"]
EXIT_INTERRUPTED = STATUS_EXIT["interrupted"]

#: what stopped a run -> its exit code ("quit": the dashboard's q)
#: (128 plus the signal's number; "operator": the stop command, docs/mavlink.md)
SIGNAL_EXIT = {"SIGINT": 128 + signal.SIGINT, "SIGTERM": 128 + signal.SIGTERM, "quit": 128 + signal.SIGINT,
               "operator": 128 + signal.SIGINT}


def exit_for(status: str, stopped_by: str | None = None) -> int:
    """The exit code of a result with ``status``; a run a signal ended exits with the
    signal's code (``stopped_by``: "SIGINT", "SIGTERM", "quit" or None)."""
    if stopped_by in SIGNAL_EXIT:
        return SIGNAL_EXIT[stopped_by]
    return STATUS_EXIT.get(status, EXIT_INTERNAL)


def help_epilog() -> str:
    """The exit codes as ``--help`` shows them (one line each)."""
    lines = ["exit codes:"]
    lines += [f"  {code:<4} {meaning}" for code, _, meaning in EXIT_CODES]
    return "\n".join(lines)


def add_command(subparsers, name: str, *, help: str, description: str, examples: list[str]):
    """A subcommand's parser whose ``--help`` ends with its examples and this table."""
    import argparse

    epilog = "examples:\n" + "".join(f"  {e}\n" for e in examples) + "\n" + help_epilog()
    return subparsers.add_parser(name, help=help, description=description, epilog=epilog,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)


def markdown_table() -> str:
    """The exit codes as the README's table."""
    rows = ["| code | status | meaning |", "|---:|---|---|"]
    rows += [f"| {code} | {status or '-'} | {meaning} |" for code, status, meaning in EXIT_CODES]
    return "\n".join(rows)
