"""Shared fixture: the built-in simulated cell (real MuJoCo), with its ground truth overridable per test."""
import pytest

from drivers.registry import open_devices
from throwctl.rig import load_rig


@pytest.fixture
def make_cell():
    """make_cell(rig=None, **sim) → Devices; `sim` overrides [sim] truth (servo_lag_s=0.05, seed=3, …)."""
    opened = []

    def make(rig=None, **sim):
        rig = rig or load_rig()
        if sim:
            rig = rig.model_copy(update={"sim": rig.sim.model_copy(update=sim)})
        devices = open_devices(rig.model_dump())
        opened.append(devices)
        return devices

    yield make
    for devices in opened:
        devices.close()
