"""The one error every reader of a session file raises (the reader and repair both, so neither imports the
other for it)."""


class SessionLogError(Exception):
    """A file that cannot be read as a session; the message is one line naming the file and the reason."""
