"""The exit codes of every ``aligner`` command: one table, read by the CLI, the live
service, ``--help`` and the README's table (a test checks both against it).

A result's status decides its exit code; a run ended by a signal before its result is
``interrupted``, 130 for SIGINT (or the dashboard's ``q``) and 143 for SIGTERM (128 plus
the signal's number, as a shell reports a process a signal ended).
"""

from __future__ import annotations

#: ``(code, status, meaning)``; status is the ``aligner.result/1`` status the code
#: stands for (None: no result document)
EXIT_CODES = (
    (0, "aligned", "aligned: every attitude sigma below its target or settled"),
    (1, None, "an internal error (a bug: please report it with the command line)"),
    (2, "not_converged", "not converged: a sigma still above its target and still falling"),
    (3, "no_data", "no usable IMU data"),
    (4, "bad_input", "bad input or configuration: a usage error, an unknown name, a value out of range, "
                     "a port in use, an unwritable path"),
    (5, "motion", "the vehicle moved before enough rest"),
    (6, "link_lost", "the link was lost (or never carried IMU data)"),
    (7, "failed", "the estimator's arithmetic failed: no attitude is given"),
    (130, "interrupted", "interrupted by SIGINT or the dashboard's q (the estimate so far is in the result)"),
    (143, "interrupted", "interrupted by SIGTERM (the estimate so far is in the result)"),
)

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 4
EXIT_INTERRUPTED = 130

#: status -> exit code (``interrupted``: SIGINT's; :func:`exit_for` tells SIGTERM's)
STATUS_EXIT = {}
for _code, _status, _ in EXIT_CODES:
    if _status is not None:
        STATUS_EXIT.setdefault(_status, _code)
del _code, _status

#: what stopped a run -> its exit code ("quit": the dashboard's q)
SIGNAL_EXIT = {"SIGINT": 130, "SIGTERM": 143, "quit": 130, "operator": 130}  # "operator": the stop command (docs/mavlink.md)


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
