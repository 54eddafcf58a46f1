"""The two kinds of failure the command line tells apart by its exit status.

`BadInput` (exit 2): what the user gave cannot be used (a case field, an option, a file, an
output folder); nothing was run, or what ran was not theirs to lose. Every error class of the
harness that means "bad input" derives from it (CaseError, OutputError, InputError, RunError,
DatasetError, ...). `RunFailed` (exit 1): the input was fine, the work ran and failed, or
ended with nothing to show (every point of a sweep refused or failed). Any other exception
during the work is a failed run too (exit 1), never "bad input"."""

from __future__ import annotations


class BadInput(ValueError):
    """Bad input: exit 2, the message names what and what is allowed."""


class RunFailed(RuntimeError):
    """A run or a study failed, or produced nothing: exit 1, the message says why."""
