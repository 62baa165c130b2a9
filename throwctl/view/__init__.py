"""`throwctl view SESSION.mcap [--save OUT.rrd] [--serve]`: a recorded session in Rerun, with its layout.

Three parts:

* reading (`read`, `session_data`): `read_session(log)` reads the file once (Rerun's MCAP reader, Arrow) and
  gives the low-rate channels as the dicts `SessionLog.messages()` gives, the high-rate ones (joint states, /tf,
  frames) as arrays; `session_data` adds the rig attachment and the throws;
* the mapping (pure, no I/O; `mapping` and a module per theme: `robot`, `throws_3d`, `joints`, `camera`,
  `events`, over `send`; `layout`): `build(data)` turns them into `Send` items (an entity path, its time columns
  and Rerun component columns, or a static archetype) and `blueprint(data)` makes the stored default layout.
  Every stream goes out as columns (`rr.send_columns`), never one `rr.log` per message;
* the shell (`command`, `rrd`, `viewer`): `view()` writes the items and the blueprint to an `.rrd` (a temporary
  file renamed into place, so a failure never leaves a partial or empty file) and, unless only saving, starts
  the real viewer binary (`rerun_cli/rerun`, not the Python wrapper) bound to 127.0.0.1 in its own process
  group, and stops that group on Ctrl-C (or SIGTERM/SIGHUP).

Timelines: `time` (device clock, duration, the MCAP log time exactly) on everything; `throw` (sequence) on what
belongs to a throw (its own `throw` field, else the throw whose span holds the time); `throw_time` (duration
since the throw's release command: its gripper "open" command, else the plan's time + `t_release_command`)
on the per-throw entities and the event logs, so throws line up.

Entities (`k` = throw):

    /world                              z up; /world/floor (a thin box at the rig's floor height)
    /world/robot/base/shoulder/…/tcp    one Transform3D per /tf frame (the tree as /tf gives it), with axes
    /world/robot/links|joints           LineStrips3D parent → child origins per /tf message; the origins
    /world/throws/k/target              the target disc (Ellipsoids3D, from the plan: position, normal, radius)
    /world/throws/k/release/point|velocity   planned release point, release velocity (Arrows3D, 0.2 s long)
    /world/throws/k/predicted_landing   the plan's landing
    /world/throws/k/ball                the object (Points3D) at each /projectile/pose
    /world/throws/k/trajectory          the whole flight (LineStrips3D), at the last pose
    /world/throws/k/landing/truth|camera  the sim's touch-down and the camera's landing
    /world/camera                       Transform3D + Pinhole from /camera/landing/calibration
    /world/camera/image                 EncodedImage per frame; /world/camera/image/landing: the detection pixel
    /tactile/image                      the tactile probe's gel frames; /tactile/image/flow: its marker flow (×100)
    /arm/q|qd/<joint>/measured|commanded   Scalars per joint (measured and commanded in one plot per joint)
    /throws/k/q/<joint>                 measured q of throw k on throw_time (the lined-up plots)
    /gripper, /projectile/state         StateChange lanes (open/closed; in flight/landed)
    /events                             TextLog: plan, gripper commands, release, result per throw
    /log                                TextLog of the session's /log channel

The robot comes from `/tf` when the file has it. Files without `/tf` (format 1) get the same frames derived
from the measured joint state at 50 Hz with the recorder's own function (`codecs.tf_message`) and the rig
attachment's kinematics (`rig.toml`): one code path after that.
"""
from throwctl.view.command import ViewReport, convert, view
from throwctl.view.errors import ViewError
from throwctl.view.session_data import UR_JOINTS as JOINTS
from throwctl.view.layout import blueprint
from throwctl.view.mapping import build
from throwctl.view.read import read_session
from throwctl.view.session_data import session_data
from throwctl.view.viewer import free_port, viewer_binary

__all__ = ["JOINTS", "ViewError", "ViewReport", "blueprint", "build", "convert", "free_port", "read_session",
           "session_data", "view", "viewer_binary"]
