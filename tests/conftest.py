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
        devices = open_devices(rig.device_set())
        opened.append(devices)
        return devices

    yield make
    for devices in opened:
        devices.close()


@pytest.fixture(autouse=True)
def _own_working_directory(tmp_path_factory, monkeypatch):
    """Each test runs in an empty directory: sessions read calibration records from ./calibration/records, so
    a record written by one test (or on the developer's machine) must not change another test's throws."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))
