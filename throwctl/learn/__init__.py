"""DartBot's tactile policy (seed 001): its task as a Gymnasium environment (env), TD3 training with the paper's
Table II (train), and the paper's evaluation protocol with baselines (evaluate). Needs the `[learn]` extra
(stable-baselines3, gymnasium, torch); `require()` says so in one line when it is missing."""
from __future__ import annotations


class LearnMissing(RuntimeError):
    """The [learn] extra is not installed."""


class TrainError(ValueError):
    """A training or a policy that cannot be used as asked (a bad setting, a directory that is not a
    training's): one line."""


def require() -> None:
    """Import-check the learning stack, naming the extra to install."""
    missing = []
    for module in ("gymnasium", "stable_baselines3", "torch"):
        try:
            __import__(module)
        except ImportError:
            missing.append(module)
    if missing:
        raise LearnMissing(f"{', '.join(missing)} not installed: pip install -e '.[learn]' (stable-baselines3, "
                           "gymnasium and torch==2.13.0, a CPU build)")
