"""Exit codes of every ``etdac`` command, defined once.

0 success; 1 internal failure or a run that ended early; 2 bad input (one
line on stderr, nothing written); 3 a required verification check did not pass.
"""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    OK = 0
    INTERNAL = 1
    INPUT = 2
    REQUIRED = 3
    #: stopped by SIGINT (Ctrl-C) or SIGTERM: 128 + the signal's number, as a shell reports it
    INTERRUPTED = 130
    TERMINATED = 143


EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_REQUIRED = (ExitCode.OK, ExitCode.INTERNAL, ExitCode.INPUT,
                                                      ExitCode.REQUIRED)
