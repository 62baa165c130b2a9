"""The session as text and lanes: /events (plan, gripper commands, release, result per throw), /log (the
session's /log channel), and the /gripper (open/closed) and /projectile/state (in flight/landed) lanes."""
from __future__ import annotations

from throwctl.view.send import Send, send_rows
from throwctl.view.session_data import SessionData

# /log levels → Rerun's TextLog levels
_LEVELS = {"debug": "DEBUG", "info": "INFO", "warning": "WARN", "warn": "WARN", "error": "ERROR",
           "critical": "CRITICAL", "fatal": "CRITICAL", "trace": "TRACE"}


def events(d: SessionData) -> list[Send]:
    """/events, and the /gripper and /projectile/state lanes the same messages give."""
    import rerun as rr

    ev: list[tuple[float, int | None, str, str]] = []     # t, throw, level, text
    grip: list[tuple[float, int | None, str]] = []
    obj: list[tuple[float, int | None, str]] = []
    for th in d.throws:
        p = th.plan
        if p is not None:
            tg = (p.get("target") or {}).get("position")
            rel = p.get("release") or {}
            text = f"throw {th.index} planned: target {_fmt(tg)}"
            if isinstance(rel.get("speed"), (int, float)):
                text += f", release {rel['speed']:.2f} m/s"
            if isinstance(rel.get("elevation_deg"), (int, float)):
                text += f" at {rel['elevation_deg']:.0f}°"
            if isinstance(p.get("flight_time_s"), (int, float)):
                text += f", flight {p['flight_time_s']:.2f} s"
            ev.append((th.plan_t, th.index, "INFO", text))
    for m in d.messages.get("/gripper/command", []):
        cmd = str(m.get("command"))
        ev.append((float(m["t"]), m.get("throw"), "INFO", f"throw {m.get('throw')}: gripper {cmd}"
                   + (" (release command)" if cmd == "open" else "")))
        grip.append((float(m["t"]), m.get("throw"), {"open": "open", "loosen": "loose"}.get(cmd, "closed")))
    for m in d.messages.get("/gripper/release", []):
        ev.append((float(m["t"]), m.get("throw"), "INFO",
                   f"throw {m.get('throw')}: object released ({m.get('source', '?')})"))
        obj.append((float(m["t"]), m.get("throw"), "in flight"))
    stats = {m["throw"]: m for m in d.messages.get("/loop/stats", [])}
    for m in d.messages.get("/throw/result", []):
        r = m.get("result") or {}
        k = m.get("throw")
        text = result_text(k, r)
        s = stats.get(k)
        if s is not None:
            text += f"; loop {s.get('cycles')} cycles, {s.get('missed_deadlines')} missed"
        ev.append((float(m["t"]), k, "INFO" if r.get("hit") else "WARN", text))
        if r.get("landing") is not None or r.get("landing_truth") is not None:
            obj.append((float(m["t"]), k, "landed"))
    out: list[Send] = []
    if grip:
        out.append(Send("/gripper", static=rr.StateConfiguration(values=["open", "closed"], labels=["open", "closed"],
                                                                 colors=[0x4CAF50FF, 0xEF5350FF])))
    if obj:
        out.append(Send("/projectile/state", static=rr.StateConfiguration(
            values=["in flight", "landed"], colors=[0xFFA726FF, 0x42A5F5FF])))
    ev.sort(key=lambda e: e[0])
    if ev:
        send_rows(d, out, "/events", [e[0] for e in ev],
                  lambda r: rr.TextLog.columns(text=[ev[i][3] for i in r], level=[ev[i][2] for i in r]),
                  given=[e[1] for e in ev], per_throw=True)
    for entity, states in (("/gripper", grip), ("/projectile/state", obj)):
        states.sort(key=lambda e: e[0])
        if states:
            send_rows(d, out, entity, [e[0] for e in states],
                      lambda r, states=states: rr.StateChange.columns(state=[states[i][2] for i in r]),
                      given=[e[1] for e in states], per_throw=True)
    return out


def result_text(k, r: dict) -> str:
    """A throw's result as one line: hit or miss and where, or that no landing was seen and why."""
    source = r.get("landing_source", "?")
    if r.get("landing") is None:
        # the session's own reason; a file written before results carried it has the camera's at most
        why = r.get("unseen_reason") or (r.get("camera") or {}).get("reason")
        return f"throw {k}: no landing seen ({source})" + (f": {why}" if why else "")
    text = f"throw {k}: {'hit' if r.get('hit') else 'miss'}, landing {_fmt(r.get('landing'))} ({source})"
    err = r.get("error_m")
    if isinstance(err, (int, float)):
        text += f", {err * 1e3:.1f} mm from the target"
    return text


def session_log(d: SessionData) -> list[Send]:
    """/log, on throw_time too where a line falls in a throw."""
    import rerun as rr

    ms = d.messages.get("/log", [])
    if not ms:
        return []
    out: list[Send] = []
    text = [str(m.get("text", "")) for m in ms]
    level = [_LEVELS.get(str(m.get("level", "info")).lower(), str(m.get("level", "info")).upper()) for m in ms]
    send_rows(d, out, "/log", [float(m["t"]) for m in ms],
              lambda r: rr.TextLog.columns(text=[text[i] for i in r], level=[level[i] for i in r]), per_throw=True)
    return out


def _fmt(v) -> str:
    """A position as (x, y, z) to the millimetre, for the event texts."""
    if v is None:
        return "none"
    try:
        return "(" + ", ".join(f"{float(x):.3f}" for x in v) + ")"
    except (TypeError, ValueError):
        return str(v)
