"""Session recording: MCAP files written off the control thread, and read back.

    from throwctl.record import Recorder, open_session
"""
from .reader import SessionLog, SessionLogError, open_session
from .topics import TOPICS, lookup
from .writer import Recorder, RecordingError, RecordStats

__all__ = [
    "TOPICS",
    "Recorder",
    "RecordStats",
    "RecordingError",
    "SessionLog",
    "SessionLogError",
    "lookup",
    "open_session",
]
