"""The exit statuses every ``phasecat`` command shares (the table in docs/cli.md, "Exit status").

No import here loads anything heavy: ``phasecat --help`` and the error paths use it.
"""

from __future__ import annotations

#: the command did what it was asked
OK = 0
#: it ran, but part of the work failed or did not finish (a failed frame set, no working OpenCL device)
FAILED = 1
#: bad input: an option, a file, a missing optional package, a folder that cannot be written
BAD_INPUT = 2
#: ``--strict``: the result was written but carries a quality flag of severity ``error``
FLAGGED = 3
#: a service it needs cannot be reached or does not exist yet: catalogue server, database, broker, store
UNAVAILABLE = 4
#: interrupted (Ctrl-C)
INTERRUPTED = 130


class ServiceUnavailable(Exception):
    """A service the command needs cannot be reached, or its database does not exist yet (exit status 4).

    The message is the whole line after ``phasecat CMD: error:``: what was tried and what to do.
    """
