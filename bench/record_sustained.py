"""Sustained recording: 500 Hz joint state (measured + commanded) and 30 Hz 720p JPEG frames, paced to the
wall clock, through the real Recorder — does anything drop, and what does recording cost the control thread?

The frames are real renders of the simulated landing camera (kinect.sim, 1280×720), JPEG-encoded once before
the timed run (rendering is not what is measured) and cycled. The loop writes exactly what a session writes
per 2 ms cycle (measured and commanded joint state; a frame every 33.3 ms) and sleeps to the next cycle.
It runs in 1 s runs (500 cycles) that alternate between the two ways joint states can be handed over: a loop
run's cycle journal (`Recorder.cycles`, the run's setpoints written in bulk before it, `reserve_ms`; each
cycle's measured state copied into its row and the row stamped, `journal_us`) or two `write()` calls a cycle
(`write_us`) — which record the same messages.
Afterwards the file is read back and every message counted.

    /work/venv/bin/python bench/record_sustained.py [--quick]
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

PERIOD_S = 0.002
FRAME_EVERY = 15            # cycles: 30 Hz at 500 Hz


def frames(n: int) -> list[bytes]:
    """`n` JPEGs of the simulated landing camera, the target at a few positions."""
    import cv2

    from drivers.registry import open_devices
    from throwctl.rig import Rig
    dev = open_devices(Rig().device_set())
    out = []
    try:
        for k in range(n):
            dev.truth.set_target((1.5 + 0.1 * k, 0.1 * k, 0.0), (0, 0, 1), 0.15, True)
            ok, buf = cv2.imencode(".jpg", dev.camera.capture().color, [cv2.IMWRITE_JPEG_QUALITY, 90])
            out.append(buf.tobytes())
    finally:
        dev.close()
    return out


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from throwctl.record.journal import T_MEASURED
    from throwctl.record.reader import open_session
    from throwctl.record.topics import IMAGE_TOPIC
    from drivers.ur5e.model import ur5e
    from throwctl.record.writer import Recorder

    duration = 10.0 if a.quick else 60.0
    jpegs = frames(4)
    n = int(duration / PERIOD_S)
    write_s = np.zeros(n)
    late_s = np.zeros(n)
    q = [0.0, -1.6, 1.2, -1.2, -1.57, 0.0]
    q_measured, zeros = np.array(q), np.zeros(6)          # as a JointState holds them
    run_cycles = int(1.0 / PERIOD_S)
    journal_runs = np.arange(n) // run_cycles % 2 == 0
    reserve_s = []
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        path = Path(tmp) / "sustained.mcap"
        rec = Recorder(path, {"bench": {"name": "record_sustained"}},
                       robot=ur5e(base_position=[0.0, 0.0, 0.5], tool_length=0.15))
        wall = time.perf_counter
        t0 = wall()
        run = None
        for k in range(n):
            due = t0 + k * PERIOD_S
            while (now := wall()) < due:
                time.sleep(max(0.0, due - now - 2e-4) if due - now > 3e-4 else 0)
            late_s[k] = wall() - due
            t = k * PERIOD_S
            if journal_runs[k] and k % run_cycles == 0:        # a run starts: its setpoints in bulk
                r0 = wall()
                run = rec.cycles([(q, zeros, zeros)] * min(run_cycles, n - k), 0)
                run.start(t, PERIOD_S)
                reserve_s.append(wall() - r0)
            w0 = wall()
            if journal_runs[k]:
                row, q_row, qd_row = run.cells[k % run_cycles]
                q_row[:] = q_measured
                qd_row[:] = zeros
                row[T_MEASURED] = t
            else:
                rec.write("/arm/joint_state/measured", t, {"t": t, "q": q, "qd": [0.0] * 6})
                rec.write("/arm/joint_state/commanded", t, {"t": t, "throw": 0, "q": q, "qd": [0.0] * 6,
                                                             "qdd": [0.0] * 6})
            if k % FRAME_EVERY == 0:
                rec.write(IMAGE_TOPIC, t, {"t": t, "frame_id": "landing_cam", "data": jpegs[k // FRAME_EVERY % 4],
                                           "format": "jpeg", "throw": 0, "role": "after", "index": k})
            write_s[k] = wall() - w0
            if run is not None and ((k + 1) % run_cycles == 0 or k == n - 1):   # the run ends
                run.close()
                run = None
        elapsed = wall() - t0
        c0 = time.perf_counter()
        stats = rec.close()
        close_s = time.perf_counter() - c0
        log = open_session(path)
        counts = log.summary
        size = path.stat().st_size
    images = counts.get(IMAGE_TOPIC, 0)
    expected = {"/arm/joint_state/measured": n, "/arm/joint_state/commanded": n,
                IMAGE_TOPIC: (n + FRAME_EVERY - 1) // FRAME_EVERY}
    all_there = all(counts.get(k, 0) == v for k, v in expected.items())
    C.emit(C.result(
        "record_sustained", a.quick, duration_s=round(elapsed, 2), cycles=n,
        messages_written=stats.total, dropped=stats.dropped_total, dropped_by_topic=stats.dropped,
        read_back=counts, all_messages_read_back=all_there, images=images,
        jpeg_kb_mean=round(sum(len(j) for j in jpegs) / len(jpegs) / 1024, 1),
        file_mb=round(size / 1e6, 1), mb_per_s=round(size / 1e6 / elapsed, 2),
        write_us=C.pct(write_s[~journal_runs], 1e6, 2), journal_us=C.pct(write_s[journal_runs], 1e6, 2),
        reserve_ms=C.pct(np.array(reserve_s), 1e3, 2),
        cycle_late_us=C.pct(late_s, 1e6, 1), close_s=round(close_s, 2),
        target_dropped=0, meets_target=stats.dropped_total == 0 and all_there))
    return 0


if __name__ == "__main__":
    sys.exit(main())
