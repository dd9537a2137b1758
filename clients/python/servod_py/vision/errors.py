"""servod-vision's errors by exit code."""


class InputError(Exception):
    """Bad input: exit code 2, nothing published or written."""
