"""The one exception type the add-on raises for bad input, with a message meant for the user."""


class RainError(ValueError):
    """Bad settings or scene for the rain method; the message says what to change."""
