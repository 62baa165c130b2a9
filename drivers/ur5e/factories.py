"""Registry factories for the RTDE-driven UR5e and a gripper on one of its digital outputs."""
from __future__ import annotations

from drivers.ur5e.emulator_truth import EmulatorTruth
from drivers.ur5e.rtde import RtdeArm, RtdeConfig, UrIoGripper


def open_arm(section: dict, rig: dict, shared: dict) -> RtdeArm:
    cfg = RtdeConfig(host=section["host"], period_s=section["period_s"], lookahead_s=section["servo_lookahead_s"],
                     gain=section["servo_gain"], upper_range_registers=section["upper_range_registers"])
    shared["arm"] = RtdeArm(cfg)
    # throwctl's own emulator tells where the object really went; a real controller does not (None)
    shared["truth"] = EmulatorTruth.probe(cfg.host)
    return shared["arm"]


def open_gripper(section: dict, rig: dict, shared: dict) -> UrIoGripper:
    arm = shared.get("arm")
    if not isinstance(arm, RtdeArm):
        raise ValueError("gripper.ur_io needs the arm to be ur5e.rtde (it is wired to the arm's controller)")
    return UrIoGripper(arm.config.host, section["output"], section["open_level"], arm,
                       arm.config.upper_range_registers)
