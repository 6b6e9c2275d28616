"""The error every user-facing entry point turns into a clear message."""


class SkinShadingError(Exception):
    """Bad input or a state the extension cannot work with; the message says what to do."""
