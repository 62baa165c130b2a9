"""Which calibration is in force for a rig: the latest matching record, else the rig file's values.

`in_force(rig)` is what a session plans with and names in its metadata: the values (release_delay_s,
tracking_lag_s), the records they came from, one hash over both, and the warnings an operator must see at the
start (no record, a record for another gripper, a record whose content no longer matches its hash).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from calibration import records as rec

VALUE_KEYS = ("release_delay_s", "tracking_lag_s")


@dataclass(frozen=True)
class InForce:
    values: dict                  # release_delay_s, tracking_lag_s
    records: tuple = ()           # the Records the values came from
    hash: str = ""                # sha256 over the values and the records' hashes
    warnings: tuple = ()          # one line each, for the session's /log and the CLI
    sources: dict = field(default_factory=dict)   # value name → record path or "rig file"

    def metadata(self) -> dict:
        """JSON-ready: what a session writes into its `calibration` metadata record."""
        return {"hash": self.hash, "records": [r.summary() for r in self.records], **self.values,
                "sources": dict(self.sources)}


def in_force(rig, records_dir: Path | str | None = None) -> InForce:
    """The calibration values the planner should use for `rig` (a throwctl.rig.Rig)."""
    cal = rig.calibration
    values = {k: float(getattr(cal, k)) for k in VALUE_KEYS}
    sources = {k: "rig file" for k in VALUE_KEYS}
    used: list[rec.Record] = []
    warnings: list[str] = []
    if cal.use_records:
        d = Path(records_dir if records_dir is not None else cal.records_dir)
        gripper = rec.gripper_id(rig.gripper)
        found, problems = rec.scan(d, "release_delay", rig.name)
        warnings += [f"{p}: ignored" for p in problems]
        matching = [r for r in found if r.gripper == gripper]
        if found and found[-1].gripper != gripper:
            r = found[-1]
            warnings.append(f"record {r.path} was made for gripper {r.gripper}, this rig has {gripper}: not used")
        if matching:
            r = matching[-1]
            for k in VALUE_KEYS:
                if k in r.values:
                    values[k] = float(r.values[k])
                    sources[k] = str(r.path)
            used.append(r)
        else:
            warnings.append(f"no release-delay record for rig {rig.name} (gripper {gripper}) in {d}: using the "
                            f"rig file's {cal.release_delay_s * 1e3:.1f} ms")
    digest = rec.content_hash({"values": values, "records": [r.sha256 for r in used]})
    return InForce(values=values, records=tuple(used), hash=digest, warnings=tuple(warnings), sources=sources)
