"""Errors the CLI turns into one-line messages and exit codes (never tracebacks)."""

from __future__ import annotations


class InputError(Exception):
    """Bad user input: a file, a key in it, and what is wrong. The CLI exits with code 2."""

    exit_code = 2

    def __init__(self, source: str, key: str | None, problem: str) -> None:
        self.source = str(source)
        self.key = key
        self.problem = problem
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = f"{self.source}: {self.key}" if self.key else self.source
        return f"{where}: {self.problem}"


class SynthesisError(Exception):
    """LMI synthesis did not produce a certified gain set (status and failing block named)."""

    exit_code = 1


class OutputError(Exception):
    """An output file could not be written (full disk, file-size limit, no permission): the
    message names the file; the CLI exits with code 1. What was written before is kept
    (``.part`` logs stay readable by ``replay``)."""

    exit_code = 1

    def __init__(self, path: str, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ClusterError(Exception):
    """A sweep's work unit failed on a Dask cluster (not bad input): the command exits 1."""

    exit_code = 1
