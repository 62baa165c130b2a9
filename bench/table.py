"""Render bench/out/results.jsonl (or the file given) as the Markdown results table used in bench/README.md.

    /work/venv/bin/python bench/table.py [bench/out/results.jsonl]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def rows(d: dict) -> list[tuple[str, str, str, str]]:
    b = d["bench"]
    ok = lambda v: "yes" if v else "**no**"  # noqa: E731
    if b == "plan_throw":
        g = (d.get("stages") or {}).get("groups_mean_ms", {})
        split = ", ".join(f"{k} {v:.2f}" for k, v in sorted(g.items(), key=lambda kv: -kv[1]))
        return [("plan_throw", f"plan median / p90 / p99 ({d['plans']} plans, {d['targets']} targets)",
                 f"{d['median_ms']:.2f} / {d['p90_ms']:.2f} / {d['p99_ms']:.2f} ms",
                 f"median ≤ {d['target_median_ms']} ms: {ok(d['meets_target'])}"),
                ("", "mean per stage group (instrumented)", split + " ms" if split else "—", "")]
    if b == "loop_work":
        off = d["recording_off_us"]
        out = [("loop_work", f"loop work p50 / p99 / max, recording on ({d['cycles']['recording_on']} cycles)",
                f"{d['p50_us']:.1f} / {d['p99_us']:.1f} / {d['max_us']:.1f} µs",
                f"p99 ≤ {d['target_p99_us']:.0f} µs: {ok(d['meets_target'])}"),
               ("", "same, recording off (nothing recorded)",
                f"{off['p50']:.1f} / {off['p99']:.1f} / {off['max']:.1f} µs",
                f"p99 ratio on/off {d['p99_ratio_on_over_off']}, target ≤ {d.get('target_ratio', 1.1):g}: "
                f"{ok(d['p99_ratio_on_over_off'] is not None and d['p99_ratio_on_over_off'] <= d.get('target_ratio', 1.1))}")]
        nj = d.get("recording_on_except_joint_states_us")
        if nj and nj.get("n"):
            out.append(("", "same, everything recorded but the control-rate joint states (diagnostic)",
                         f"{nj['p50']:.1f} / {nj['p99']:.1f} / {nj['max']:.1f} µs",
                         f"p99 ratio to off {d['p99_ratio_on_except_joint_states_over_off']}"))
        return out
    if b == "paced_loop":
        on, off, base = d["recording_on"], d["recording_off"], d.get("platform_sleep_only", {})
        fmt = lambda x: (f"{x['error_ms']['p50']:.3f} / {x['error_ms']['p99']:.3f} / {x['error_ms']['max']:.2f} ms, "  # noqa: E731
                         f"{x['missed_cycles']} missed, longest streak {x.get('longest_miss_streak', '?')}")
        inter = f", in {d['segment_s']:g} s segments alternating with off" if d.get("segment_s") else ""
        out = [("paced_loop", f"period error p50 / p99 / max, recording on ({d['duration_s']:.0f} s{inter}, "
                              f"{d['rate_hz']} Hz, {on['cycles']} cycles)", fmt(on),
                f"p99 ≤ {d['target_p99_ms']} ms: {ok(d['meets_target'])}"),
               ("", "same, recording off", fmt(off), "")]
        if d.get("work_p99_ratio_on_over_off") is not None:
            w = d["work_p99_us"]
            out.append(("", "loop work p99 at real time, recording on / off",
                        f"{w['recording_on']:.1f} / {w['recording_off']:.1f} µs",
                        f"ratio {d['work_p99_ratio_on_over_off']}, target ≤ {d['target_work_ratio']:g}: "
                        f"{ok(d['work_p99_ratio_on_over_off'] <= d['target_work_ratio'])}"))
        if d.get("cycle_time_p99_ratio_on_over_off") is not None:
            c_on, c_off = on["cycle_time_ms"], off["cycle_time_ms"]
            out.append(("", "cycle time (stamp to stamp) p50 / p99 / max, recording on / off",
                        f"{c_on['p50']:.3f} / {c_on['p99']:.3f} / {c_on['max']:.2f} ms / "
                        f"{c_off['p50']:.3f} / {c_off['p99']:.3f} / {c_off['max']:.2f} ms",
                        f"p99 ratio on/off {d['cycle_time_p99_ratio_on_over_off']}"))
        if "error_ms" in base:
            out.append(("", "platform baseline: sleep_until_wall only", fmt(base), ""))
        return out
    if b == "sim_throughput":
        off = d["recording_off"]
        return [("sim_throughput", f"real-time factor, throws/s, wall per throw p50 ({d['throws']} throws)",
                 f"{d['real_time_factor']:.1f}×, {d['throws_per_s']:.2f}/s, {d['wall_per_throw_ms']['p50']:.0f} ms",
                 f"RTF ≥ {d['target_real_time_factor']:.0f}×: {ok(d['meets_target'])}"),
                ("", "same, recording off",
                 f"{off['real_time_factor']:.1f}×, {off['throws_per_s']:.2f}/s, {off['wall_per_throw_ms']['p50']:.0f} ms",
                 "")]
    if b == "landing_detect":
        pf, acc = d["per_frame_ms"], d["accuracy"]
        return [("landing_detect", f"detection per 1280×720 frame p50 / p90 / p99 / max ({d['frames_timed']} frames)",
                 f"{pf['p50']:.2f} / {pf['p90']:.2f} / {pf['p99']:.2f} / {pf['max']:.2f} ms",
                 f"p99 ≤ {d['target_p99_ms']:g} ms: {ok(d['meets_target'])}"),
                ("", f"camera vs truth ({d['landings']} landings); render p50 (not judged)",
                 f"mean {acc['mean_mm']:.2f} mm, max {acc['max_mm']:.2f} mm, {acc['missed']} missed; "
                 f"{d['render_ms']['p50']:.0f} ms", "")]
    if b == "rtde_loop":
        r, s, cpu = d["rtde"], d["sim_paced"], d["cpu_core_share"]
        fmt = lambda x: (f"{x['error_ms']['p50']:.3f} / {x['error_ms']['p99']:.3f} / {x['error_ms']['max']:.2f} ms, "  # noqa: E731
                         f"{x['missed_cycles']} missed on the wall grid, {x['loop_missed_deadlines']} by the "
                         f"loop (max late {x['loop_max_late_ms']:.1f} ms)"
                         + (f", robot clock re-anchored {x['grid_reanchors']}× "
                            f"(+{', +'.join(f'{v:.0f}' for v in x['grid_reanchor_shifts_ms'][:8])}"
                            f"{', …' if len(x['grid_reanchor_shifts_ms']) > 8 else ''} ms)"
                            if x.get("grid_reanchors") else "")
                         + (f"; {x['controller']['stalls_not_in_log']} more pauses than the emulator's log keeps: "
                            "the grid after the first of them is off by their length, not the loop's error"
                            if (x.get("controller") or {}).get("stalls_not_in_log") else ""))
        return [("rtde_loop", f"period error p50 / p99 / max, RTDE vs emulator ({d['duration_s']:.0f} s, "
                              f"{d['rate_hz']} Hz, {r['cycles']} cycles, recording on)", fmt(r),
                 f"p99 ≤ {d['target_p99_ms']} ms, missed ≤ {d['target_missed_share']:.1%}: "
                 f"{ok(d['meets_target'])}"),
                ("", "same trajectory on the paced in-process sim", fmt(s),
                 f"p99 ratio RTDE/sim {d['p99_ratio_rtde_over_sim']}"),
                *([("", "platform floor: a loop that only sleeps to the same grid, the client's scheduling",
                    f"{f['error_ms']['p50']:.3f} / {f['error_ms']['p99']:.3f} / {f['error_ms']['max']:.2f} ms, "
                    f"{f['missed_cycles']} missed ({d['platform_floor_missed_share']:.2%})", "")]
                  if (f := d.get("platform_floor")) else []),
                *([("", "servoJ cycles the controller ran without a new setpoint (emulator's count)",
                    f"{d['controller_missed']['without_new_setpoint']} of {d['controller_missed']['servo_cycles']} "
                    f"({d['controller_missed']['share']:.2%})", "")] if d.get("controller_missed") else []),
                ("", "CPU, share of one core (RTDE run): emulator / client / writer; sim run: client / writer",
                 f"{cpu['emulator']:.2f} / {cpu['client']:.2f} / {cpu['writer']:.2f}; "
                 f"{cpu['sim_client']:.2f} / {cpu['sim_writer']:.2f}", "")]
    if b == "record_sustained":
        w, j, r = d["write_us"], d.get("journal_us"), d.get("reserve_ms")
        return [("record_sustained", f"{d['duration_s']:.0f} s at 500 Hz state (measured + commanded) + 30 Hz 720p "
                                     f"JPEG ({d['jpeg_kb_mean']:.0f} kB), paced to the wall clock",
                 f"{d['messages_written']} written, {d['dropped']} dropped, all read back: "
                 f"{ok(d['all_messages_read_back'])}; {d['mb_per_s']:.2f} MB/s",
                 f"0 dropped: {ok(d['meets_target'])}"),
                ("", "two write() calls per cycle, control thread: p50 / p99 / max",
                 f"{w['p50']:.1f} / {w['p99']:.1f} / {w['max']:.0f} µs", ""),
                *([("", "the cycle journal instead (what the loop does): state copied into the row + stamp; "
                        "a 500-cycle run's reserve p50 / max",
                    f"{j['p50']:.1f} / {j['p99']:.1f} / {j['max']:.0f} µs; {r['p50']:.2f} / {r['max']:.2f} ms", "")]
                  if j else [])]
    if b == "view_convert":
        return [("view_convert", f"`view --save` vs `rerun mcap convert`, {d['duration_s']:.0f} s session "
                                 f"({d['messages']} messages, {d['mcap_mb']:.0f} MB), median of {d['rounds']}",
                 f"{d['view_s']:.2f} s vs {d['native_convert_s']:.2f} s: {d['ratio']:.2f}× "
                 f"(CPU {d['cpu_ratio']:.2f}×)", f"≤ {d['target_ratio']:g}×: {ok(d['meets_target'])}")]
    if b == "cold_cycle":
        u, r50, r99 = d["us"], d["ratio_p50"], d["ratio_p99"]
        f = lambda x: f"{x['p50']:.1f} / {x['p90']:.1f} / {x['p99']:.1f} µs"  # noqa: E731
        out = [("cold_cycle", f"a cycle-sized trajectory sample + limit check, p50 / p90 / p99 "
                               f"({d['cycles_per_mode']} cycles each, interleaved): back to back",
                 f(u["back_to_back"]), "not judged"),
                ("", "the same once per 2 ms, sleeping between / spinning between",
                 f"{f(u['period_sleep'])} / {f(u['period_spin'])}",
                 f"p50 {r50['period_sleep']:g}× / {r50['period_spin']:g}×, p99 {r99['period_sleep']:g}× / "
                 f"{r99['period_spin']:g}× back to back")]
        reads = d.get("state_read_us")
        if reads:
            out += [("", f"the measured state read, back to back / once per 2 ms sleeping: {what}",
                     f"{f(reads[w]['back_to_back'])} / {f(reads[w]['period_sleep'])}", "")
                    for w, what in (("state", "arm.state() (recording off)"),
                                    ("journal_state", "into its cycle-journal row + stamp (recording on)"))]
        return out
    return [(b, "?", "?", "?")]


def main() -> int:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent / "out" / "results.jsonl")
    ds = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    print("| bench | figure | result | target |")
    print("|---|---|---|---|")
    for d in ds:
        for r in rows(d):
            print("| " + " | ".join(r) + " |")
    m = ds[0]["machine"]
    quick = any(d["quick"] for d in ds)
    print()
    print(f"Machine: {m['cores']} cores (nproc), {m['cpu_model']}, {m['uname']}, Python {m['python']}; "
          f"{m['date']}; commit {m['git']['commit']}{' (dirty)' if m['git']['dirty'] else ''}"
          f"{'; QUICK runs' if quick else ''}.")
    loads = ", ".join(f"{d['bench']} {d['machine']['other_processes']['other_cpu_share']:.0%}"
                      for d in ds if d["machine"].get("other_processes"))
    if loads:
        print(f"CPU used by other processes during each run (share of both cores): {loads}.")
    steal = ", ".join(f"{d['bench']} {d['machine']['other_processes']['steal_share']:.0%}" for d in ds
                      if (d["machine"].get("other_processes") or {}).get("steal_share") is not None)
    if steal:
        print(f"CPU time the hypervisor gave to other guests (steal, share of both cores): {steal}.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
