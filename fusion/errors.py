"""Errors of the estimation core."""


class FusionError(ValueError):
    """Input the fusion cannot use; the message says what and where."""


class InputError(FusionError):
    """A bad input file or column: carries the file and line it points at."""

    def __init__(self, path: str, line: int | None, problem: str):
        self.path, self.line, self.problem = path, line, problem
        where = f"{path}:{line}" if line is not None else path
        super().__init__(f"{where}: {problem}")
