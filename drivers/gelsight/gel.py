"""How the gel's markers move under a contact: a small linear-elastic model (pure), the core of the simulated
GelSight.

A contact is its centre on the gel (px on the processed frame), its normal force, its tangential force in the
gel's plane and its torque about the gel's normal. Each part moves the markers by its own kernel, and the
parts add (the gel is taken as linear, as Taxim's superposition and FOTS's kernels take it):
* normal force dilates: markers are pushed outwards from the centre, the most at one `spread` from it and
  fading beyond (the gel bulges around an indenter), `DILATE_PX_PER_N` px per newton at that peak;
* shear translates: every marker moves with the tangential force, by `SHEAR_PX_PER_N` px per newton at the
  centre, fading with a Gaussian of `spread` (the gel far from the contact stays put);
* torque twists: markers turn about the centre, `TWIST_RAD_PER_NM` rad per N·m at the centre, fading the same
  way, so a marker at radius r moves r·θ(r) tangentially.
Directions are the frame's: x right, y down; a positive torque turns the markers clockwise as the frame shows
them (so `throwctl.perception.tactile.features` reads a negative twist).

The gains are estimates for a GelSight Mini's gel (~2 mm marker pitch, ~31.5 px): a 1 N press bulges the
markers by ~1 px, a 1 N shear moves them by ~4 px, 10 N·mm of twist turns them by ~0.02 rad; what a throw's
grasp produces (a few newtons of grip, a 4 g dart's weight, its moment about the fingers) then moves markers
by fractions of a pixel to a few pixels, as real probes do.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DILATE_PX_PER_N = 1.0
SHEAR_PX_PER_N = 4.0
TWIST_RAD_PER_NM = 2.0
SPREAD_PX = 40.0


@dataclass(frozen=True)
class Contact:
    centre: tuple[float, float]              # px on the processed frame
    normal_n: float                          # pressing into the gel, N (≥ 0)
    shear_n: tuple[float, float] = (0.0, 0.0)   # in the gel's plane, N, frame axes
    torque_nm: float = 0.0                   # about the gel's normal, N·m
    spread_px: float = SPREAD_PX


def displacement(markers: np.ndarray, contacts: list[Contact]) -> np.ndarray:
    """Each marker's displacement (n, 2) px under the contacts (their effects add)."""
    out = np.zeros_like(markers, dtype=float)
    for c in contacts:
        if c.normal_n < 0:
            raise ValueError(f"a normal force pulls nothing out of a gel: {c.normal_n} N")
        k = markers - np.asarray(c.centre, float)
        r = np.linalg.norm(k, axis=1, keepdims=True)
        s = c.spread_px
        fade = np.exp(-0.5 * (r / s) ** 2)
        unit = k / np.maximum(r, 1e-9)
        out += DILATE_PX_PER_N * c.normal_n * unit * (r / s) * np.exp(0.5) * fade        # peak at r = s
        out += SHEAR_PX_PER_N * np.asarray(c.shear_n, float) * fade
        theta = TWIST_RAD_PER_NM * c.torque_nm * fade
        out += np.concatenate([-k[:, 1:2], k[:, 0:1]], axis=1) * theta                   # r·θ, tangential
    return out
