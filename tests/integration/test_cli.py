"""The CLI contract, through the installed console script: one JSON object with --json, one clear line on
errors, non-zero exit codes, and a session file for every verb that simulates."""
import json
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from throwctl.record.reader import open_session
from throwctl.rig import load_rig

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]


def errors(stderr: str) -> list[str]:
    """The error lines (a person also sees start-up warnings on stderr, each on its own line)."""
    return [line for line in stderr.strip().splitlines() if not line.startswith("warning: ")]


def _data_end(mcap: bytes) -> int:
    """Where an MCAP file's DataEnd record starts: the footer (the last 29 bytes before the closing magic)
    gives the summary's offset, and DataEnd (opcode, length, CRC: 13 bytes) comes right before it."""
    summary_start = struct.unpack_from("<Q", mcap, len(mcap) - 8 - 29 + 9)[0]
    assert mcap[summary_start - 13] == 0x0F, "DataEnd"
    return summary_start - 13


def run(*args, cwd=None):
    return subprocess.run(EXE + list(args), capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.timeout(120)
def test_throw_json(tmp_path):
    p = run("throw", "--target", "1.8", "-0.4", "0", "--json", "--seed", "3", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)  # exactly one JSON object: anything else on stdout fails here
    for key in ("target", "landing", "error_m", "hit", "release", "session"):
        assert key in out
    for key in ("planned_t", "commanded_t", "actual_t", "q", "qd", "velocity"):
        assert key in out["release"]
    assert out["hit"] and out["error_m"] < 0.04
    assert Path(out["session"]).parent == tmp_path
    log = open_session(out["session"])
    assert log.summary["/throw/result"] == 1
    assert log.messages("/throw/result")[0]["result"]["landing"] == out["landing"]


@pytest.mark.timeout(120)
def test_demo_prints_a_summary_and_the_session(tmp_path):
    p = run("demo", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    assert p.stdout == ""                          # human text goes to stderr
    assert "mean error" in p.stderr and "session:" in p.stderr
    sessions = list(tmp_path.glob("*-demo.mcap"))
    assert len(sessions) == 1 and open_session(sessions[0]).summary["/throw/result"] == 4


@pytest.mark.timeout(120)
def test_a_landing_the_camera_could_not_score_says_why_instead_of_a_miss(tmp_path):
    """A target that does not hold what lands on it, the camera's burst round the touch-down turned off: the ball
    rolls on, the camera sees it still moving, so the table shows no landing and no hit or miss, and a line says
    why."""
    rig = tmp_path / "rolling.toml"
    rig.write_text(load_rig().to_toml().replace("sticky = true", "sticky = false")
                   .replace("burst_frames = 7", "burst_frames = 0"))
    assert "sticky = false" in rig.read_text() and "burst_frames = 0" in rig.read_text()
    p = run("throw", "--target", "1.159111", "0.310583", "0", "--rig", str(rig), "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    assert "throw 0: no landing seen: object still moving" in p.stderr, p.stderr
    row = next(line for line in p.stderr.splitlines() if line.startswith("│ 0 "))
    cells = [c.strip() for c in row.strip("│").split("│")]
    assert cells[2:5] == ["—", "—", "—"], row           # landing, error, hit


@pytest.mark.parametrize("target,why", [(("10", "0", "0"), "out of reach"),
                                        (("1.5", "0", "-0.5"), "below the floor"),
                                        (("0.05", "0", "0.2"), "hit the robot itself"),
                                        (("1e200", "0", "0"), "beyond any throw's reach"),
                                        (("1.7", "-inf", "0"), "not a point")])
def test_refused_targets_exit_nonzero_with_one_line(tmp_path, target, why):
    p = run("throw", "--target", *target, "--json", "--out", str(tmp_path))
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and why in p.stderr      # no numpy warnings either
    failure = json.loads(p.stdout)            # --json: the failure is the one object a script reads
    assert failure["exit_code"] == 2 and why in failure["error"] and failure["error"] in p.stderr
    # the session records the refusal, and that nothing moved
    (session,) = tmp_path.glob("*.mcap")
    log = open_session(session)
    assert log.summary.get("/arm/joint_state/commanded", 0) == 0
    assert why in log.messages("/log")[-1]["text"]


def test_plan_json_has_no_motion(tmp_path):
    p = run("plan", "--target", "1.7", "0", "0.75", "--normal", "-1", "0", "0", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    plan = json.loads(p.stdout)
    assert plan["envelope"]["ok"] and plan["t_release_command"] < plan["t_release_measured"]
    assert not list(tmp_path.rglob("*.mcap"))


def test_negative_numbers_in_any_float_spelling_are_values_not_options(tmp_path):
    # argparse takes only -1 and -.5 for numbers: -1e-1 read as an option ("expected 3 arguments")
    p = run("plan", "--target", "1.7", "-1e-1", "7.5E-1", "--normal", "-1.", "0", "0", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["target"]["position"] == [1.7, -0.1, 0.75]
    p = run("plan", "--target", "1.7", "-inf", "0", "--json", cwd=tmp_path)
    assert p.returncode == 2 and "not a point" in json.loads(p.stdout)["error"]
    p = run("plan", "--target", "1.7", "--oops", "0")          # an option is still an option
    assert p.returncode == 2 and "expected 3 arguments" in p.stderr


def test_rig_show_is_a_valid_rig(tmp_path):
    p = run("rig", "show")
    assert p.returncode == 0
    f = tmp_path / "cell.toml"
    f.write_text(p.stdout)
    assert load_rig(f) == load_rig()


def test_malformed_rig_names_the_key(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[arm]\ntype = "ur5e.real"\n[projectile]\nmass = 1\n')
    p = run("throw", "--target", "1.7", "0", "0", "--rig", str(f), "--out", str(tmp_path))
    assert p.returncode != 0
    assert "arm.type: must be one of 'ur5e.sim'" in p.stderr and "projectile.mass: unknown key" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_every_verb_has_help_with_an_example():
    for verb in ("demo", "throw", "plan", "rig", "emulate", "doctor", "calibrate", "session", "view", "replay",
                 "probe", "sweep", "train", "evaluate"):
        p = run(verb, "--help")
        assert p.returncode == 0 and "example: throwctl" in p.stdout


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_interrupt_mid_throw_stops_and_keeps_the_recording(tmp_path, sig):
    import signal
    import time
    rig = tmp_path / "paced.toml"
    # the interruption is tested, not timing: a host stall must not end the throw first (DeadlineMissed)
    rig.write_text(load_rig().to_toml().replace("paced = false", "paced = true")
                   .replace("missed_deadline_streak = 10", "missed_deadline_streak = 100"))
    assert "missed_deadline_streak = 100" in rig.read_text()
    proc = subprocess.Popen(EXE + ["throw", "--target", "1.7", "0", "0", "--rig", str(rig), "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60

    while not list(tmp_path.glob("*.mcap")) and time.monotonic() < deadline:
        time.sleep(0.02)
    (path,) = tmp_path.glob("*.mcap")
    header = path.stat().st_size                   # metadata, rig, schemas: written before anything moves
    while path.stat().st_size < header + 20_000 and time.monotonic() < deadline:
        time.sleep(0.02)                           # joint states on disk (flushed every 0.5 s): moving
    time.sleep(0.3)                                # well inside the ~4 s wall-clock-paced throw
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and len(errors(err)) == 1
    (session,) = tmp_path.glob("*.mcap")
    log = open_session(session)                    # closed properly: it has its summary
    n = log.summary["/arm/joint_state/measured"]
    assert 50 < n < 1500, n                        # part of the throw, every sample up to the interrupt
    assert log.summary.get("/throw/result", 0) == 0


def test_calibrate_camera_on_the_sim_writes_a_record(tmp_path):
    p = run("calibrate", "camera", "--json", "--records", str(tmp_path))
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["ids"] == [0, 1, 2, 3] and out["reprojection_rms_px"] < 1.0
    record = json.loads(Path(out["record"]).read_text())
    assert record["sha256"] == out["sha256"]


def test_doctor_says_what_to_fix_when_nothing_answers():
    p = run("doctor", "--host", "127.0.0.250", "--json")
    assert p.returncode == 1
    out = json.loads(p.stdout)
    assert not out["ok"] and "check the robot is on" in out["checks"][0]["fix"]


@pytest.mark.timeout(240)
def test_calibrate_release_delay_live_then_from_the_session(tmp_path):
    records = tmp_path / "records"
    p = run("calibrate", "release-delay", "--throws", "4", "--json", "--records", str(records), "--out",
            str(tmp_path))
    assert p.returncode == 0, p.stderr
    live = json.loads(p.stdout)
    assert live["n"] >= 3 and abs(live["delay_s"] - 0.030) < 0.003     # the built-in cell's true delay
    assert Path(live["record"]).parent == records and live["previous"]["record"] is None
    p = run("calibrate", "release-delay", "--from", live["session"], "--json", "--records", str(records))
    assert p.returncode == 0, p.stderr
    again = json.loads(p.stdout)
    assert again["delay_s"] == pytest.approx(live["delay_s"], abs=1e-12) and again["n"] == live["n"]
    assert again["previous"]["record"] == live["record"]                # the first record is kept and named
    assert len(list(records.glob("*.json"))) == 2
    # the same session twice would count its throws twice (n 4 from 2 usable throws, a narrower interval)
    p = run("calibrate", "release-delay", "--from", live["session"], str(Path(live["session"]).parent / ".." /
            Path(live["session"]).parent.name / Path(live["session"]).name), "--records", str(records))
    assert p.returncode == 4 and "a session given more than once" in p.stderr, p.stderr
    assert len(list(records.glob("*.json"))) == 2
    # a session whose writer was killed is repaired first, as view and replay do (it was "no summary")
    data = Path(live["session"]).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:_data_end(data)])            # every chunk, no summary: a writer killed after its last
    p = run("calibrate", "release-delay", "--from", str(cut), "--json", "--records", str(tmp_path / "r2"))
    assert "recovered" in p.stderr and "cut.repaired.mcap" in p.stderr and "no summary" not in p.stderr, p.stderr
    assert p.returncode == 0, p.stderr
    repaired = json.loads(p.stdout)
    assert repaired["sessions"] == [str(tmp_path / "cut.repaired.mcap")]
    assert repaired["n"] == live["n"] and repaired["delay_s"] == pytest.approx(live["delay_s"], abs=1e-12)
    # later sessions plan with the newest record
    from calibration.in_force import in_force
    rig = load_rig()
    rig = rig.model_copy(update={"calibration": rig.calibration.model_copy(update={"records_dir": str(records)})})
    cal = in_force(rig)
    assert cal.values["release_delay_s"] == again["delay_s"] and not cal.warnings


def test_calibrate_release_delay_refuses_sessions_without_landings(tmp_path):
    p = run("throw", "--target", "1.7", "0", "0", "--json", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    session = json.loads(p.stdout)["session"]
    p = run("calibrate", "release-delay", "--from", session, "--records", str(tmp_path / "r"))
    assert p.returncode == 4 and p.stderr.count("\n") == 1, p.stderr
    assert "release-delay calibration failed:" in p.stderr and "need at least 3" in p.stderr


def test_a_bad_seed_or_an_unusable_output_folder_is_one_line(tmp_path):
    p = run("throw", "--target", "1.5", "0", "0", "--seed", "-1", "--out", str(tmp_path))
    assert p.returncode == 2 and p.stderr == ("throwctl: bad rig: command line: sim.seed: Input should be greater "
                                              "than or equal to 0 (got -1)\n"), p.stderr
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    p = run("demo", "--out", str(blocker / "logs"))
    assert p.returncode == 3 and p.stderr.endswith(
        f"throwctl: RecordingError: cannot create the session folder {blocker / 'logs'}: Not a directory\n"), p.stderr
    assert "Traceback" not in p.stderr


def test_calibration_arguments_that_cannot_work_are_one_line(tmp_path):
    p = run("calibrate", "camera", "--frames", "0", "--records", str(tmp_path / "r"))
    assert p.returncode == 2 and "argument --frames: must be at least 1, got 0" in p.stderr, p.stderr
    assert not (tmp_path / "r").exists()
    a_file = tmp_path / "records.json"
    a_file.write_text("{}")
    p = run("calibrate", "camera", "--records", str(a_file))          # was a FileExistsError traceback
    assert p.returncode == 2 and p.stderr.endswith(
        f"throwctl: cannot write the record to {a_file}: it is a file, not a folder\n"), p.stderr
    assert a_file.read_text() == "{}"


def test_calibrate_release_delay_refuses_too_few_throws_before_anything_moves(tmp_path):
    p = run("calibrate", "release-delay", "--throws", "2", "--yes", "--out", str(tmp_path / "logs"),
            "--records", str(tmp_path / "r"))
    assert p.returncode == 4 and p.stderr == "throwctl: release-delay calibration failed: 2 throws: need at least 3\n"
    assert not (tmp_path / "logs").exists()                        # no session: nothing was opened, nothing moved
    p = run("calibrate", "release-delay", "--throws", "99999999999", "--yes", "--out", str(tmp_path / "logs"))
    assert p.returncode == 4 and "99999999999 throws: at most 1000 in one run" in p.stderr, p.stderr   # (it hung,
    assert not (tmp_path / "logs").exists()                        # planning every aim point, gigabytes)
    rig = tmp_path / "no-camera.toml"
    rig.write_text('[camera]\ntype = "none"\n')
    p = run("calibrate", "release-delay", "--rig", str(rig), "--throws", "3", "--yes", "--out", str(tmp_path / "logs"))
    assert p.returncode == 4 and "the rig has no camera" in p.stderr and "calibration throws" not in p.stderr, p.stderr
    assert not (tmp_path / "logs").exists()


@pytest.mark.timeout(180)
def test_view_saves_a_session_and_repairs_one_whose_writer_died(tmp_path):
    import rerun as rr
    p = run("throw", "--target", "1.8", "0.3", "0", "--json", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    session = Path(json.loads(p.stdout)["session"])
    p = run("view", str(session), "--save", str(tmp_path / "full.rrd"))
    assert p.returncode == 0, p.stderr
    paths = {str(e) for e in rr.chunk.RrdReader(tmp_path / "full.rrd").store().schema().entity_paths()}
    assert {"/world/throws/0/target", "/world/camera/image", "/log"} <= paths
    # a recording cut where its writer died (no summary, no footer): repaired next to it, then shown. The cut
    # is past the first complete chunk (a fixed fraction of the file fell inside the only chunk on a fast run,
    # and then nothing is recoverable)
    data = session.read_bytes()
    with open(session, "rb") as f:
        chunks = [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length)
                  for c in make_reader(f).get_summary().chunk_indexes]
    at = (chunks[0][1] + chunks[-1][1]) // 2 if len(chunks) > 1 else chunks[0][1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:at])
    p = run("view", str(cut), "--save", str(tmp_path / "cut.rrd"))
    assert p.returncode == 0, p.stderr
    assert "recovered" in p.stderr and "cut.repaired.mcap" in p.stderr
    assert (tmp_path / "cut.rrd").stat().st_size > 10_000 and cut.read_bytes() == data[:at]
    # nothing recoverable: one clear line, no .rrd
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    p = run("view", str(tmp_path / "junk.mcap"), "--save", str(tmp_path / "junk.rrd"))
    assert p.returncode == 2 and len(errors(p.stderr)) == 1 and "not an MCAP file" in p.stderr
    assert not (tmp_path / "junk.rrd").exists()


def test_python_m_throwctl_in_a_folder_with_calibration_records(tmp_path):
    """`python -m throwctl` puts the working directory on sys.path: a lab folder whose ./calibration/records
    holds records must not shadow the installed `calibration` package (it did: AttributeError on in_force)."""
    (tmp_path / "calibration" / "records").mkdir(parents=True)
    p = subprocess.run([sys.executable, "-m", "throwctl", "throw", "--target", "1.7", "0", "0", "--json",
                        "--out", str(tmp_path / "logs")], cwd=tmp_path, capture_output=True, text=True, timeout=150)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["throw"] == 0


@pytest.mark.parametrize("host,why", [("", "no address given"), ("a..b", "is not a host name or an IP address"),
                                      ("127.0.0.200:30004", "without brackets or a port"),
                                      ("[::1]", "without brackets or a port")])
def test_doctor_names_a_host_that_cannot_be_an_address(host, why):
    # "." or "a..b" was a UnicodeError traceback; a port or brackets "Name or service not known"
    p = run("doctor", "--host", host, "--json")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and why in p.stderr, p.stderr
    assert why in json.loads(p.stdout)["error"]


@pytest.mark.parametrize("argv,moves", [
    (["throw", "--target", "1.7", "0", "0"], True), (["demo"], True), (["session"], True),
    (["calibrate", "release-delay"], True), (["calibrate", "release-delay", "--from", "a.mcap"], False),
    (["calibrate", "camera"], False), (["replay", "s.mcap"], True), (["replay", "s.mcap", "--perception"], False),
    (["view", "s.mcap"], False), (["plan", "--target", "1.7", "0", "0"], False)])
def test_an_interruption_says_the_arm_was_stopped_only_where_it_moves(argv, moves):
    # calibrating from recorded sessions, or from the camera alone, said "the arm was stopped"
    from throwctl.cli import _moves, _parser
    assert _moves(_parser().parse_args(argv)) is moves


@pytest.mark.parametrize("flags,why", [
    (["--cpu", "-1"], "--cpu -1: not one of the CPUs this process may use"),
    (["--realtime", "0"], "--realtime 0: a SCHED_FIFO priority is 1 to 99"),
    (["--latency-ms", "inf"], "latency and jitter must be numbers from 0 to 10000 ms (got inf and 0 ms)"),
    (["--jitter-ms", "nan"], "latency and jitter must be numbers from 0 to 10000 ms (got 0 and nan ms)"),
    (["--drop-at", "inf"], "drop at: a controller time in seconds, got inf"),
    (["--host", ""], "--host: no address given"),                 # it listened on every interface
    (["--version", "5.99999999999"], "controller version '5.99999999999': a UR5e runs PolyScope 5")])
def test_emulate_refuses_flags_it_cannot_use_before_listening(flags, why):
    # --cpu -1 (ValueError) and --latency-ms inf (OverflowError) were tracebacks after the servers started
    p = run("emulate", "ur5e", "--host", "127.0.0.241", *flags)
    assert p.returncode == 2 and p.stderr.startswith(f"throwctl: {why}") and p.stderr.count("\n") == 1, p.stderr


def test_names_too_long_for_the_file_system_are_one_line_errors(tmp_path):
    # Path.exists() itself raises for them: OSError tracebacks from --out, view --save and replay
    long = str(tmp_path / ("a" * 300))
    for args, why in ((["throw", "--target", "1.7", "0", "0", "--out", long, "--json"],
                       "cannot create the session folder"),
                      (["replay", long + ".mcap"], "cannot read: File name too long"),
                      (["view", long + ".mcap", "--save", "x.rrd"], "cannot read: File name too long")):
        p = run(*args, cwd=tmp_path)
        assert p.returncode in (2, 3) and "Traceback" not in p.stderr and why in p.stderr, (args, p.stderr)
    session = run("throw", "--target", "1.7", "0", "0", "--json", "--out", str(tmp_path))
    p = run("view", json.loads(session.stdout)["session"], "--save", long + ".rrd")
    assert p.returncode == 2 and p.stderr.strip().endswith(".rrd: File name too long"), p.stderr


@pytest.mark.parametrize("argv, why", [
    (["throw", "--target", "1.7", "0", "0", "--out", ""], "argument --out: an empty name"),
    (["replay", "s.mcap", "--rig", " "], "argument --rig: an empty name"),
    (["calibrate", "camera", "--records", ""], "argument --records: an empty name"),
    (["view", "s.mcap", "--save", ""], "argument --save: an empty name"),
    (["view", "s.mcap", "--serve", "--web-port", "70000"], "argument --web-port: must be from 1 to 65535"),
    (["view", "s.mcap", "--port", "0"], "argument --port: must be from 1 to 65535"),
])
def test_an_empty_name_or_a_port_that_cannot_be_is_refused_before_anything_is_written(tmp_path, argv, why):
    p = run(*argv, cwd=tmp_path)            # an empty --out was the current folder
    assert p.returncode == 2 and why in p.stderr, p.stderr
    assert not list(tmp_path.iterdir())
