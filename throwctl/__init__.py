"""throwctl: plan, execute, record, replay and calibrate robot throws."""
__version__ = "0.1.0"
