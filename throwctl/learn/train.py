"""TD3 on DartBot's task (throwctl.learn.env), with the paper's Table II as the defaults.

A training directory holds `policy.zip` (SB3's TD3), `replay_buffer.pkl` (~210 MB at Table II's 1e6 buffer:
SB3 allocates it whole), `training.json` (the settings, the darts, the throws so far, the tactile scale and the
rig's name: what `evaluate` and `throw --policy` need to use the policy as it was trained), `checkpoints/` (the
policy every `checkpoint_every` throws, the newest with its replay buffer) and `throws/` (every training throw's
session, one MCAP per dart, viewable and replayable like any: ~0.8 MB per throw). `--resume DIR`
continues from a directory's policy and replay buffer, into that directory.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from throwctl.learn import TrainError
from throwctl.learn.env import TACTILE_SCALE_PX, TACTILE_VALUES, DartCells, DartEnv, TactileScale
from throwctl.paths import make_folder
from throwctl.plan.dart_throw import DartAction
from throwctl.rig import Rig

POLICY_FILE = "policy.zip"
BUFFER_FILE = "replay_buffer.pkl"
META_FILE = "training.json"


CHOICES = {"tactile_norm": ("fixed", "standard")}
ACTOR_STARTS = ("random", "base")     # or an action of Table I's
START_INSET = 0.98     # a start at an end of Table I's range is taken this far in: tanh reaches ±1 only at infinity
TAKES = {"net_arch": "e.g. 256x256", "action_weights": "four weights ≥ 0 for ψ, h_o, α_o, t, e.g. 10,1,1,1",
         "actor_init": f"{', '.join(ACTOR_STARTS)} or an action of Table I, ψ°,h_o mm,α_o°,t s"}


@dataclass(frozen=True)
class TrainSettings:
    """Table II of the paper; every value can be overridden (`throwctl train --set KEY=VALUE`)."""

    learning_rate: float = 1e-4
    batch_size: int = 128
    learning_starts: int = 300
    train_freq_episodes: int = 5
    gradient_steps: int = 1
    gamma: float = 0.99
    tau: float = 0.005
    action_noise: float = 0.05
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    buffer_size: int = 1_000_000
    net_arch: tuple[int, ...] = (256, 256)
    seed: int = 1
    # Beyond Table II (its values leave them as the paper's TD3):
    actor_init: str = "random"    # "base": the actor's last layer zeroed, so the untrained policy is the base throw;
                                  # or an action of Table I in its units, "ψ°,h_o mm,α_o°,t s": the policy throws it
    reward_scale: float = 1.0     # rewards as TD3 learns from them, times this (the env's rewards unchanged)
    action_cost: float = 0.0      # and less this times |action − start|² first (a trust region about where the actor
                                  # starts: the base throw unless actor_init is an action), each of ψ, h_o, α_o, t
    action_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)     # weighted by these
    weight_decay: float = 0.0     # L2 on the actor's and critics' weights (Adam's): a critic that cannot learn
                                  # one throw's luck by heart, an actor drawn back to the base throw
    tactile_norm: str = "fixed"   # the policy's view of the probe (throwctl.learn.env.TactileScale): "fixed", each
    tactile_scale_px: float = TACTILE_SCALE_PX   # value over tactile_scale_px; "standard", standardised over
    tactile_probes: int = 10                     # tactile_probes probes of each training dart before the first throw
    tactile_axes: int = 0                        # and > 0: projected onto that many of their principal axes

    def with_overrides(self, pairs: list[str]) -> "TrainSettings":
        """KEY=VALUE pairs (net_arch as 256x256, action_weights as 10,1,1,1), each checked against the field's
        type."""
        kinds = {f.name: f.type for f in fields(self)}
        changes = {}
        for pair in pairs:
            key, sep, text = pair.partition("=")
            if not sep or key not in kinds:
                raise TrainError(f"--set {pair}: KEY=VALUE with KEY one of {', '.join(kinds)}")
            try:
                if key == "net_arch":
                    value = tuple(int(x) for x in text.lower().split("x"))
                    if not value or min(value) < 1:
                        raise ValueError
                elif key == "action_weights":
                    value = tuple(float(x) for x in text.split(","))
                    if len(value) != 4 or min(value) < 0:
                        raise ValueError
                elif key in CHOICES:
                    if text not in CHOICES[key]:
                        raise ValueError
                    value = text
                elif key == "actor_init":
                    if text not in ACTOR_STARTS:
                        DartAction.parse(text)
                    value = text
                else:
                    value = (int if kinds[key] == "int" else float)(text)
            except ValueError as e:
                takes = TAKES.get(key) or (f"one of {', '.join(CHOICES[key])}" if key in CHOICES else kinds[key])
                why = f" ({e})" if key == "actor_init" else ""
                raise TrainError(f"--set {pair}: {key} takes {takes}{why}") from None
            changes[key] = value
        return replace(self, **changes)

    @classmethod
    def stored(cls, values: dict) -> "TrainSettings":
        """The settings as training.json keeps them: JSON's lists back to tuples; a setting that an older
        directory lacks takes its default."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    def start(self) -> np.ndarray | None:
        """Where the untrained policy acts, in [-1, 1]^4 (None: wherever SB3's random initialisation puts it)."""
        if self.actor_init == "random":
            return None
        if self.actor_init == "base":
            return np.zeros(4)                  # the middle of every range of Table I's
        return np.clip(DartAction.parse(self.actor_init).unit(), -START_INSET, START_INSET)


@dataclass
class Progress:
    """What training has done so far (the progress line, the final report)."""

    throws: int = 0
    episodes: int = 0
    hits: int = 0
    errors_m: list[float] = field(default_factory=list)
    started: float = field(default_factory=time.perf_counter)

    @property
    def hit_rate(self) -> float:
        return self.hits / self.throws if self.throws else 0.0

    @property
    def mean_error_m(self) -> float | None:
        return float(np.mean(self.errors_m)) if self.errors_m else None

    def line(self, total: int) -> str:
        err = "—" if self.mean_error_m is None else f"{self.mean_error_m * 100:.1f} cm"
        return (f"throws {self.throws}/{total}  episodes {self.episodes}  hit {self.hit_rate * 100:.0f} %  "
                f"mean error (hits) {err}  {time.perf_counter() - self.started:.0f} s")


def _callback(progress: Progress, total: int, report: Callable[[str], None] | None, every: int, out: Path):
    from stable_baselines3.common.callbacks import BaseCallback

    class _Watch(BaseCallback):
        """Counts throws, hits and errors; says the progress line; saves checkpoints (the replay buffer with the
        newest); stops at the budget."""

        last: Path | None = None

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                progress.throws += 1
                if info.get("hit"):
                    progress.hits += 1
                    progress.errors_m.append(info["error_m"])
                progress.episodes += int(done)
                if report is not None and (done or progress.throws == total):
                    report(progress.line(total))
                if every and progress.throws % every == 0:
                    where = out / "checkpoints" / f"throw-{progress.throws}"
                    where.mkdir(parents=True, exist_ok=True)
                    self.model.save(where / POLICY_FILE)
                    self.model.save_replay_buffer(where / BUFFER_FILE)
                    if self.last is not None:        # ~210 MB at Table II's buffer size: the newest one only
                        (self.last / BUFFER_FILE).unlink(missing_ok=True)
                    self.last = where
            # SB3 collects whole episodes when it trains per episode: the budget is a hard stop, mid-episode
            return progress.throws < total

    return _Watch()


def _learned_rewards(env, scale: float, action_cost: float = 0.0, start=None, weights=(1.0, 1.0, 1.0, 1.0)):
    """`env` as TD3 sees it: each reward less `action_cost` times the action's squared distance in [-1, 1]^4 from
    `start` (0, the base throw, when None), each value's square times its weight: a price on leaving where the
    actor starts, which keeps it where the critic has data; then times `scale` (`env` itself when neither changes
    anything)."""
    if scale == 1.0 and action_cost == 0.0:
        return env
    import gymnasium as gym
    start = np.zeros(4) if start is None else np.asarray(start, float)
    weights = np.asarray(weights, float)

    class _Learned(gym.Wrapper):
        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            cost = action_cost * float(np.sum(weights * np.square(np.clip(action, -1.0, 1.0) - start)))
            return obs, (reward - cost) * scale, terminated, truncated, info

    return _Learned(env)


def _start_at(model, unit) -> None:
    """The actor's and target actor's last linear layer set so that the untrained policy's action is `unit`
    whatever it observes (no weights, the bias tanh's inverse of it); the first actor updates move the last layer
    off it, and then the layers before it."""
    import torch as th
    for actor in (model.actor, model.actor_target):
        last = [m for m in actor.mu if isinstance(m, th.nn.Linear)][-1]
        with th.no_grad():
            last.weight.zero_()
            last.bias.copy_(th.as_tensor(np.arctanh(unit), dtype=last.bias.dtype))


def _quiet(model) -> None:
    """SB3's own logger silenced: without one set it makes an empty tempdir/SB3-<time> folder every training, and
    the progress line and training.json already say what it would."""
    from stable_baselines3.common.logger import Logger
    model.set_logger(Logger(folder=None, output_formats=[]))


def _model(env, settings: TrainSettings):
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise
    noise = NormalActionNoise(np.zeros(4), np.full(4, settings.action_noise))
    model = TD3("MlpPolicy", env, learning_rate=settings.learning_rate, buffer_size=settings.buffer_size,
               learning_starts=settings.learning_starts, batch_size=settings.batch_size, tau=settings.tau,
               gamma=settings.gamma, train_freq=(settings.train_freq_episodes, "episode"),
               gradient_steps=settings.gradient_steps, action_noise=noise, policy_delay=settings.policy_delay,
               target_policy_noise=settings.target_policy_noise, target_noise_clip=settings.target_noise_clip,
               policy_kwargs={"net_arch": list(settings.net_arch),
                              "optimizer_kwargs": {"weight_decay": settings.weight_decay}},
               seed=settings.seed, verbose=0, device="cpu")
    if (start := settings.start()) is not None:
        _start_at(model, start)
    return model


def _tactile_scale(cells: DartCells, settings: TrainSettings) -> TactileScale:
    """The scale the policy will see the probe on: fixed, or standardised over probes of the training darts (as
    the paper pre-recorded 75 probes an object), which are recorded in the training's sessions like any, and
    then perhaps projected onto their principal axes."""
    if not 0 <= settings.tactile_axes <= TACTILE_VALUES:
        raise TrainError(f"--set tactile_axes={settings.tactile_axes}: 0 (all the values) to {TACTILE_VALUES}")
    if settings.tactile_norm == "fixed":
        if settings.tactile_axes:
            raise TrainError(f"--set tactile_axes={settings.tactile_axes}: axes of standardised probes only "
                             "(with tactile_norm=standard)")
        return TactileScale.fixed(settings.tactile_scale_px)
    if settings.tactile_probes < 2:
        raise TrainError(f"--set tactile_probes={settings.tactile_probes}: at least 2 to standardise over")
    if settings.tactile_axes > (probes := settings.tactile_probes * len(cells.darts)):
        raise TrainError(f"--set tactile_axes={settings.tactile_axes}: at most the {probes} probes' "
                         f"(tactile_probes={settings.tactile_probes} of {len(cells.darts)} darts)")
    return TactileScale.of_probes([cells.session(d).probe().vector() for d in cells.darts
                                   for _ in range(settings.tactile_probes)], settings.tactile_axes)


def tactile_scale_of(meta: dict) -> TactileScale:
    """The scale a training directory's policy was trained on (directories written before scales could be
    standardised keep only their fixed scale's px)."""
    if "tactile" in meta:
        return TactileScale.from_dict(meta["tactile"])
    return TactileScale.fixed(float(meta["tactile_scale_px"]))


def read_meta(folder: Path) -> dict:
    path = Path(folder) / META_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise TrainError(f"{folder}: not a training directory (no {META_FILE}; `throwctl train --out` makes one)"
                         ) from None
    except (OSError, ValueError) as e:
        raise TrainError(f"{path}: unreadable ({e})") from None


def train(rig: Rig, darts: tuple[int, ...], throws: int, out: Path, settings: TrainSettings = TrainSettings(), *,
          resume: Path | None = None, checkpoint_every: int = 250,
          report: Callable[[str], None] | None = None) -> tuple[Progress, Path]:
    """Train for `throws` more throws (from `resume`'s policy and buffer when given) into `out`; the progress and
    the saved policy's path."""
    out = Path(out)
    if why := make_folder(out):
        raise TrainError(f"cannot create {out}: {why}")
    before = 0
    if resume is not None:
        meta = read_meta(resume)
        before = int(meta["throws"])
        settings = TrainSettings.stored(meta["settings"])
        darts = tuple(meta["darts"])
    cells = DartCells(rig, darts, out / "throws", settings.seed, "train", after=before)
    progress = Progress()
    try:
        scale = tactile_scale_of(meta) if resume is not None else _tactile_scale(cells, settings)
        env = _learned_rewards(DartEnv(cells, scale=scale), settings.reward_scale, settings.action_cost,
                               settings.start(), settings.action_weights)
        if resume is not None:
            from stable_baselines3 import TD3
            model = TD3.load(Path(resume) / POLICY_FILE, env=env, device="cpu")
            model.load_replay_buffer(Path(resume) / BUFFER_FILE)
        else:
            model = _model(env, settings)
        _quiet(model)
        model.learn(total_timesteps=throws, callback=_callback(progress, throws, report, checkpoint_every, out),
                    reset_num_timesteps=resume is None)
        model.save(out / POLICY_FILE)
        model.save_replay_buffer(out / BUFFER_FILE)
    finally:
        cells.close()
    meta = {"darts": list(darts), "throws": before + progress.throws, "episodes": progress.episodes,
            "settings": asdict(settings), "tactile": scale.to_dict(), "rig": rig.name,
            "hit_rate": progress.hit_rate, "mean_error_m": progress.mean_error_m,
            "wall_s": time.perf_counter() - progress.started}
    (out / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    return progress, out / POLICY_FILE
