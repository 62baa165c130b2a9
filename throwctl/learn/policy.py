"""A trained tactile policy as the cell uses it: the probe's twenty values in, DartBot's action out.

The observation is built as in training (throwctl.learn.env: the values on the training's tactile scale, the
previous action); the policy acts deterministically, so the same probe gives the same throw."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from throwctl.learn import TrainError
from throwctl.learn.env import TactileScale, observation
from throwctl.learn.train import POLICY_FILE, read_meta, tactile_scale_of
from throwctl.plan.dart_throw import CENTRE, DartAction


@dataclass
class TactilePolicy:
    model: object                 # stable_baselines3's TD3
    scale: TactileScale           # the training's view of the probe
    darts: tuple[int, ...]        # what it was trained on
    centre: DartAction = CENTRE

    @classmethod
    def load(cls, folder: Path) -> "TactilePolicy":
        """The policy of a training directory (or its policy.zip)."""
        from stable_baselines3 import TD3
        folder = Path(folder)
        folder = folder.parent if folder.suffix == ".zip" else folder
        meta = read_meta(folder)
        try:
            model = TD3.load(folder / POLICY_FILE, device="cpu")
        except (OSError, ValueError, KeyError) as e:
            raise TrainError(f"{folder / POLICY_FILE}: not a saved policy ({e})") from None
        return cls(model, tactile_scale_of(meta), tuple(meta["darts"]))

    def observation(self, tactile_px, previous=None) -> np.ndarray:
        return observation(tactile_px, np.zeros(4) if previous is None else previous, self.scale)

    def act(self, observation) -> np.ndarray:
        return self.model.predict(observation, deterministic=True)[0]

    def decide(self, tactile_px, previous=None) -> DartAction:
        """The throw for a probe's twenty values (and the previous action, in [-1, 1]^4, within an episode)."""
        return DartAction.from_unit(self.act(self.observation(tactile_px, previous)))
