"""Rig files: the built-in rig round-trips, and bad input names the key and what is allowed."""
import math
import os

import pytest

from throwctl.rig import Rig, RigError, load_rig, parse_rig


def test_builtin_rig_round_trips_through_toml(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(Rig().to_toml())
    assert load_rig(p) == Rig()
    assert load_rig(None) == Rig()


def test_whole_numbers_are_numbers():
    rig = parse_rig({"arm": {"base_position_m": [0, 0, 1], "speed_fraction": 1}, "sim": {"seed": 4}})
    assert rig.arm.base_position_m == (0.0, 0.0, 1.0) and rig.arm.speed_fraction == 1.0 and rig.sim.seed == 4


def test_required_keys_are_accepted():
    rig = parse_rig({"sim": {"seed": 3, "release_delay_s": 0.05, "release_jitter_s": 0.001},
                     "target": {"position_m": [1.5, 0.2, 0.0], "normal": [0, 0, 2], "radius_m": 0.1},
                     "projectile": {"mass_kg": 0.1, "radius_m": 0.04},
                     "calibration": {"release_delay_s": 0.045}})
    assert rig.sim.release_delay_s == 0.05 and rig.calibration.release_delay_s == 0.045
    assert rig.target.normal == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("data,expected", [
    ({"arm": {"type": "ur5e.realtime"}}, "arm.type: must be one of 'ur5e.sim'"),
    ({"target": {"radius": 0.1}}, "target.radius: unknown key"),
    ({"sim": {"release_delay_s": -1}}, "sim.release_delay_s: Input should be greater than or equal to 0"),
    ({"target": {"normal": [0, 0, 0]}}, "target.normal: normal must be a non-zero vector"),
    ({"projectile": {"mass_kg": "heavy"}}, "projectile.mass_kg: must be a number (not true/false or text)"),
    # true was read as 1 (a 1 s release delay, full joint speed), "0.9" as 0.9
    ({"sim": {"release_delay_s": True}}, "sim.release_delay_s: must be a number (not true/false or text) (got True)"),
    ({"arm": {"speed_fraction": "0.9"}}, "arm.speed_fraction: must be a number"),
    ({"target": {"position_m": [True, 0, 0]}}, "target.position_m: must be a number"),
    ({"sim": {"seed": True}}, "sim.seed: must be a number"),
    ({"throw": {"release_points_m": []}}, "throw.release_points_m: Tuple should have at least 1 item"),
    # an address the controller cannot have (a traceback from the name encoding, or "Name or service not known")
    ({"arm": {"host": "a..b"}}, "arm.host: 'a..b' is not a host name or an IP address"),
    ({"arm": {"host": "10.0.0.5:30004"}}, "arm.host: '10.0.0.5:30004': give the address alone, without brackets or"),
    ({"sim": None}, "a simulated arm needs a [sim] section"),
    ({"colour": "red"}, "colour: unknown key"),
    # TOML has nan and inf; NaN passes every range check, so no number in a rig may be one
    ({"arm": {"base_position_m": [math.nan, 0, 0]}}, "arm.base_position_m.0: Input should be a finite number"),
    ({"projectile": {"mass_kg": math.inf}}, "projectile.mass_kg: Input should be a finite number"),
    ({"sim": {"seed": -3}}, "sim.seed: Input should be greater than or equal to 0"),
    # limits Ruckig cannot plan with were accepted, and every plan then died inside it (RuckigError)
    ({"arm": {"max_acceleration_rad_s2": [12, 12, 14, 20, 20, 0.0]}},
     "arm.max_acceleration_rad_s2.5: Input should be greater than or equal to 0.1"),
    ({"arm": {"max_jerk_rad_s3": [300, -1, 300, 500, 500, 500]}},
     "arm.max_jerk_rad_s3.1: Input should be greater than or equal to 1"),
    ({"throw": {"elevation_step_deg": 1e-9}}, "throw.elevation_step_deg: Input should be greater than or equal"),
    # a string is not a boolean ("no" was read as false, "yes" as true)
    ({"target": {"sticky": "yes"}}, "target.sticky: Input should be a valid boolean"),
    ({"calibration": {"use_records": "no"}}, "calibration.use_records: Input should be a valid boolean"),
])
def test_bad_values_name_the_key(data, expected):
    with pytest.raises(RigError) as e:
        parse_rig(data, "my.toml")
    assert expected in str(e.value) and str(e.value).startswith("my.toml:")


def test_unreadable_files(tmp_path):
    with pytest.raises(RigError, match="no such rig file"):
        load_rig(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm\ntype=1")
    with pytest.raises(RigError, match="not valid TOML"):
        load_rig(bad)
    with pytest.raises(RigError, match="not a rig file \\(it is a folder\\)"):
        load_rig(tmp_path)
    fifo = tmp_path / "rig.fifo"
    os.mkfifo(fifo)                          # reading it would wait for a writer forever
    with pytest.raises(RigError, match="not a rig file \\(it is a device or a pipe\\)"):
        load_rig(fifo)
    deep = tmp_path / "deep.toml"
    deep.write_text("[camera]\ndistortion = " + "[" * 5000 + "]" * 5000 + "\n")      # a RecursionError traceback
    with pytest.raises(RigError, match="deep.toml: nested too deeply to be a rig file"):
        load_rig(deep)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf[sim]\nseed = 3\n")                       # "Invalid statement" at line 1
    assert load_rig(bom).sim.seed == 3
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'[arm]\nhost = "caf\xe9"\n')
    with pytest.raises(RigError, match="not a text \\(UTF-8\\) file: byte 17"):
        load_rig(latin)


def test_mismatched_devices_and_outputs_are_named():
    with pytest.raises(RigError, match="gripper.type 'gripper.sim' does not work with arm.type 'ur5e.rtde'"):
        parse_rig({"arm": {"type": "ur5e.rtde", "host": "10.0.0.5"}})
    with pytest.raises(RigError, match=r"gripper.output: must be one of tool:0, tool:1, standard:0"):
        parse_rig({"gripper": {"output": "tool:5"}})


def test_with_backend_switches_arm_gripper_and_drops_the_sim_camera():
    rig = Rig().with_backend("rtde", "10.0.0.7")
    assert (rig.arm.type, rig.arm.host, rig.gripper.type, rig.camera.type) == \
        ("ur5e.rtde", "10.0.0.7", "gripper.ur_io", "none")
    assert rig.with_backend("sim").arm.type == "ur5e.sim" and Rig().with_backend(None) == Rig()


# --------------------------------------------------------------------------------------------- the delta's cell
def test_the_builtin_delta_cell_round_trips_and_is_the_delta(tmp_path):
    rig = load_rig(cell="delta")
    assert (rig.name, rig.arm.type, rig.gripper.type, rig.throw) == ("sim-delta", "delta.sim", "gripper.sim", None)
    assert (rig.sim.release_delay_s, rig.sim.servo_lag_s) == (0.035, 0.014)       # a vacuum cup, an EGM drive
    assert (rig.calibration.release_delay_s, rig.calibration.tracking_lag_s) == (0.035, 0.014)
    assert rig.arm.model().kind == "delta" and rig.cell().robot.dof == 3
    p = tmp_path / "delta.toml"
    p.write_text(rig.to_toml())
    assert "[arm.geometry]" in p.read_text() and "[throw]" not in p.read_text()
    assert load_rig(p) == rig


def test_a_delta_file_gets_the_delta_defaults_for_what_it_leaves_out():
    rig = parse_rig({"arm": {"type": "delta.sim"}, "sim": {"seed": 5}, "calibration": {"release_delay_s": 0.04}})
    assert rig.sim.seed == 5 and rig.sim.release_delay_s == 0.035 and rig.sim.servo_lag_s == 0.014
    assert rig.calibration.release_delay_s == 0.04 and rig.calibration.tracking_lag_s == 0.014
    assert parse_rig({}).sim.release_delay_s == 0.030                             # the UR5e's, as before
    assert parse_rig({"arm": {"type": "delta.sim"}, "target": {"radius_m": 0.1}}).target.position_m == (1.1, 0, 0)


@pytest.mark.parametrize("data, expected", [
    ({"arm": {"type": "delta.sim"}, "throw": {}}, "[throw] shapes a serial arm's release candidates"),
    ({"arm": {"type": "delta.sim", "home_q_rad": [0.8, 0.8]}}, "home_q_rad: a delta without the rotation axis "
                                                                  "has 3 joints, got 2 values"),
    ({"arm": {"type": "delta.sim", "geometry": {"forearm": -1}}}, "arm.geometry.forearm: Input should be greater"),
    ({"arm": {"type": "delta.egm", "host": "10.0.0.9"}, "gripper": {"type": "gripper.sim"}},
     "gripper.type 'gripper.sim' does not work with arm.type 'delta.egm' (use 'gripper.egm')"),
])
def test_bad_delta_rigs_name_the_key(data, expected):
    with pytest.raises(RigError) as info:
        parse_rig(data)
    assert expected in str(info.value), str(info.value)


def test_cell_and_rig_file_are_one_or_the_other(tmp_path):
    with pytest.raises(RigError, match="a rig file or a built-in cell, not both"):
        load_rig(tmp_path / "x.toml", "delta")
    with pytest.raises(RigError, match=r"--cell ur10: no such built-in cell \(choose from ur5e, delta, dartbot\)"):
        load_rig(None, "ur10")


def test_a_delta_switched_to_its_controller_drives_it_over_egm():
    rig = load_rig(cell="delta").with_backend(None, "192.168.125.1")
    assert (rig.arm.type, rig.arm.host, rig.gripper.type, rig.camera.type) == ("delta.egm", "192.168.125.1",
                                                                            "gripper.egm", "none")
    assert load_rig().with_backend(None, "10.0.0.2").arm.type == "ur5e.rtde"
    with pytest.raises(RigError, match="--backend rtde: arm 'delta.sim' has no such backend"):
        load_rig(cell="delta").with_backend("rtde", "10.0.0.2")
