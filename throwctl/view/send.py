"""What the mapping produces, `Send` (one entity's rows as columns, or a static archetype), and the timelines its
rows get: `time` on every row, `throw` and `throw_time` on what belongs to a throw. Shared by every entity module,
so all of them put rows on the timelines the same way."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from throwctl.view.session_data import SessionData


@dataclass
class Send:
    """One thing to send: columns over `times` (timeline → values), or a static archetype."""

    entity: str
    columns: Any = None                                  # rr ComponentColumnList (or a list of them)
    times: dict[str, np.ndarray] = field(default_factory=dict)
    static: Any = None                                   # an archetype, or a list of archetypes

    @property
    def rows(self) -> int:
        return 0 if self.static is not None else len(next(iter(self.times.values())))


def timelines(d: SessionData, t: np.ndarray, throw: np.ndarray | None = None, *, per_throw: bool = False
              ) -> dict[str, np.ndarray]:
    """`time` always; `throw` where `throw` (−1 = none) says; `throw_time` too when `per_throw`. Callers pass
    rows of one throw (or none) when per_throw/throw is given, so every row has every timeline."""
    out = {"time": np.asarray(t, float)}
    if throw is not None:
        throw = np.asarray(throw, np.int64)
        out["throw"] = throw
        if per_throw:
            ref = {th.index: th.t_ref for th in d.throws}
            out["throw_time"] = out["time"] - np.array([ref[int(k)] for k in throw], float)
    return out


def _split_by_throw(d: SessionData, t: np.ndarray, given: list | None = None) -> list[tuple[int | None, np.ndarray]]:
    """Row indices grouped by throw: the message's own `throw` where it has one, else the throw whose window
    [start, next start) holds t; None for rows before the first throw."""
    t = np.asarray(t, float)
    if given is not None and all(isinstance(k, int) for k in given):
        ks = np.asarray(given, np.int64)
    else:
        starts = np.array([th.start for th in d.throws], float)
        idx = np.searchsorted(starts, t, side="right") - 1
        ks = np.where(idx >= 0, np.array([th.index for th in d.throws] + [-1], np.int64)[idx], -1)
        if given is not None:
            ks = np.array([g if isinstance(g, int) else k for g, k in zip(given, ks)], np.int64)
    groups = []
    for k in np.unique(ks):
        rows = np.nonzero(ks == k)[0]
        groups.append((None if k < 0 else int(k), rows))
    return groups


def send_rows(d: SessionData, out: list[Send], entity: str, t, columns_of: Callable[[np.ndarray], Any], *,
              given: list | None = None, per_throw: bool = False) -> None:
    """Rows at times `t` as columns, one Send per throw (rows before the first throw: `time` only), so every
    row of a Send has the same timelines; `per_throw` adds throw_time."""
    t = np.asarray(t, float)
    if t.size == 0:
        return
    for k, rows in _split_by_throw(d, t, given):
        throw = None if k is None else np.full(rows.size, k)
        out.append(Send(entity, columns_of(rows), timelines(d, t[rows], throw, per_throw=per_throw)))


def throw_colors(n: int) -> list[tuple[int, int, int]]:
    """One colour per throw (golden-ratio hues), the same in the cell and in the lined-up joint plots."""
    import colorsys

    return [tuple(int(255 * c) for c in colorsys.hsv_to_rgb((0.61803 * i) % 1.0, 0.75, 0.95)) for i in range(n)]
