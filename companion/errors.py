"""Errors the user can act on. Each one names what was wrong and where."""


class CompanionError(Exception):
    """Base of the errors that the CLI turns into a one-line message and an exit code."""

    exit_code = 1


class ConfigError(CompanionError):
    """A mission, camera or vehicle file is malformed: names the file, the field and the value."""

    exit_code = 2

    def __init__(self, path, field: str | None, value=None, problem: str = "", *, has_value=True):
        self.path = str(path)
        self.field = field
        self.value = value
        self.problem = problem
        where = f"field '{field}'" if field else "file"
        shown = f": value {value!r}" if (field and has_value) else ""
        super().__init__(f"{self.path}: {where}{shown}: {problem}")


class LinkError(CompanionError):
    """The autopilot could not be reached or refused a command."""

    exit_code = 3


class ModelFileError(CompanionError):
    """A model file is missing, unreadable or does not match what the config expects."""

    exit_code = 2


class InputError(CompanionError):
    """An argument names something that is not there or cannot be used (a test set, a model)."""

    exit_code = 2
