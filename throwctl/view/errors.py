"""The one error `throwctl view` raises itself (unreadable files raise the reader's SessionLogError)."""


class ViewError(Exception):
    """`view` cannot do what was asked; the message is one line naming the file (or the viewer) and why."""
