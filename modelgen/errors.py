"""Errors raised for bad input. The CLI maps them to exit code 2."""


class SpecError(ValueError):
    """A robot spec is invalid. The message names the file, the key and what is wrong."""

    def __init__(self, path, key, what):
        self.path = str(path)
        self.key = key
        self.what = what
        shown = self.path if self.path.isprintable() else repr(self.path)  # no terminal escapes
        where = f"{shown}: {key}" if key else shown
        super().__init__(f"{where}: {what}")
