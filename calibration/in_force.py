"""Which calibration is in force for a rig: the latest matching record, else the rig file's values.

`in_force(rig)` is what a session plans with and names in its metadata: the values (release_delay_s,
tracking_lag_s), the records they came from, one hash over both, and the warnings an operator must see at the
start (no record, a record made on other devices, a record whose content no longer matches its hash).

A record matches when it is for the rig's name and was made on the rig's devices (calibration/identity.py): a
record made with another `[sim]` truth, another gripper output or another controller is not used, and the
warning names the key that differs. A record written before records carried their devices (format 1, or
`devices` null) matches on its gripper alone, as it did then, and is said to carry no device identity.
`use_calibration` (the CLI's `--use-calibration FILE`) puts that one record in force whatever it was made on
(said in a warning and in the metadata); a file that is not an intact release-delay record is an error.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from calibration import records as rec
from calibration.identity import describe, device_identity, differences

VALUE_KEYS = ("release_delay_s", "tracking_lag_s")
NO_IDENTITY = "carries no device identity (written before records named their devices)"


@dataclass(frozen=True)
class InForce:
    values: dict                  # release_delay_s, tracking_lag_s
    records: tuple = ()           # the Records the values came from
    hash: str = ""                # sha256 over the values and the records' hashes
    warnings: tuple = ()          # one line each, for the session's /log and the CLI
    sources: dict = field(default_factory=dict)   # value name → record path or "rig file"
    chosen: str | None = None     # the record the operator put in force (use_calibration), else None
    residual: rec.Record | None = None   # the residual record in force (the planner's aim), else None

    def metadata(self) -> dict:
        """JSON-ready: what a session writes into its `calibration` metadata record."""
        return {"hash": self.hash, "records": [r.summary() for r in self.records], **self.values,
                "sources": dict(self.sources), "use_calibration": self.chosen,
                "residual": None if self.residual is None else self.residual.summary()}


def mismatch(record: rec.Record, rig) -> str | None:
    """How `record` was made on other devices than `rig`'s ("with sim.release_delay_s = 0.047, this rig has
    0.03"), or None when it was made on these. A record without device identity is compared by gripper only."""
    if record.devices is None:
        gripper = rec.gripper_id(rig.gripper)
        return None if record.gripper == gripper else f"for gripper {record.gripper}, this rig has {gripper}"
    diffs = differences(record.devices, device_identity(rig, record.kind))
    return f"with {describe(diffs)}" if diffs else None


def _chosen_warning(record: rec.Record, rig) -> str:
    """What the start-up warning says of a record the operator put in force."""
    why = []
    if record.rig != rig.name:
        why.append(f"made for rig {record.rig}, this rig is {rig.name}")
    if (m := mismatch(record, rig)) is not None:
        why.append(f"made {m}")
    if record.devices is None:
        why.append(NO_IDENTITY)
    text = f"record {record.path} in force as asked (--use-calibration)"
    return text + (f", although it was {'; '.join(why)}" if why else ": made on this rig's devices")


def _newest_matching(rig, d: Path, warnings: list[str], kind: str = "release_delay") -> rec.Record | None:
    """The newest intact record of `kind` in `d` for `rig`'s name and devices; what was passed over is said."""
    found, problems = rec.scan(d, kind, rig.name)
    warnings += [f"{p}: ignored" for p in problems]
    matching = [r for r in found if mismatch(r, rig) is None]
    if found and (m := mismatch(found[-1], rig)) is not None:
        warnings.append(f"record {found[-1].path} was made {m}: not used")
    if not matching:
        return None
    r = matching[-1]
    if r.devices is None:
        warnings.append(f"record {r.path} {NO_IDENTITY}: used because its gripper matches; calibrate again to "
                        f"bind the delay to these devices")
    return r


def in_force(rig, records_dir: Path | str | None = None, use_calibration: Path | str | None = None) -> InForce:
    """The calibration values the planner should use for `rig` (a throwctl.rig.Rig). `use_calibration`: a
    release-delay record file to use whatever rig and devices it was made on (RecordError when it cannot be)."""
    cal = rig.calibration
    values = {k: float(getattr(cal, k)) for k in VALUE_KEYS}
    sources = {k: "rig file" for k in VALUE_KEYS}
    warnings: list[str] = []
    if use_calibration is not None:
        r = rec.load(use_calibration, "release_delay")
        warnings.append(_chosen_warning(r, rig))
    elif cal.use_records:
        d = Path(records_dir if records_dir is not None else cal.records_dir)
        r = _newest_matching(rig, d, warnings)
        if r is None:
            warnings.append(f"no release-delay record for rig {rig.name} (gripper {rec.gripper_id(rig.gripper)}) "
                            f"in {d}: using the rig file's {cal.release_delay_s * 1e3:.1f} ms")
    else:
        r = None
    used = [] if r is None else [r]
    for k in VALUE_KEYS:
        if r is not None and k in r.values:
            values[k] = float(r.values[k])
            sources[k] = str(r.path)
    # a residual only from the records (never by --use-calibration, which names a release-delay record); none
    # is not worth a warning: physics alone is the planner's default
    residual = (_newest_matching(rig, Path(records_dir if records_dir is not None else cal.records_dir), warnings,
                                 "residual") if cal.use_records else None)
    digest = rec.content_hash({"values": values, "records": [u.sha256 for u in used],
                               **({} if residual is None else {"residual": residual.sha256})})
    return InForce(values=values, records=tuple(used), hash=digest, warnings=tuple(warnings), sources=sources,
                   chosen=None if use_calibration is None else str(r.path), residual=residual)
