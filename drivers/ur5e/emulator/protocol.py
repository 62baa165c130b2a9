"""RTDE wire format (port 30004): framing, UR's variable type table and recipe packing. Pure, no I/O.

A packet is big-endian `uint16 size` (the 3 header bytes included) + `uint8 type` + payload. TCP splits and
coalesces packets, so `PacketReader` buffers bytes and yields whole packets.

The client (ur_rtde) unpacks every data package with its *own* type table, so the types announced in a
setup reply must be UR's, exactly; a name we do not know answers `NOT_FOUND` (the client raises on it).
"""
from __future__ import annotations

import re
import struct
from dataclasses import dataclass

# ------------------------------------------------------------------------------------------ packet types
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")             # never sent: during setup the client takes it for the pending reply
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")

HEADER = struct.Struct(">HB")
MAX_PACKET = 0xFFFF

# ------------------------------------------------------------------------------------------ type table
FORMATS = {
    "BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
    "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I",
}
VECTOR_LENGTH = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}
NOT_FOUND = "NOT_FOUND"
IN_USE = "IN_USE"


def _names(types: str, names: str) -> dict[str, str]:
    return {n: types for n in names.split()}


# Controller → client (UR's RTDE guide, "Field names and associated types", outputs).
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    **_names("VECTOR6D", """target_q target_qd target_qdd target_current target_moment actual_q actual_qd
             actual_current actual_current_window actual_current_as_torque joint_control_output actual_TCP_pose
             actual_TCP_speed actual_TCP_force target_TCP_pose target_TCP_speed joint_temperatures
             actual_joint_voltage payload_inertia ft_raw_wrench"""),
    **_names("UINT64", "actual_digital_input_bits actual_digital_output_bits"),
    **_names("DOUBLE", """actual_execution_time speed_scaling target_speed_fraction actual_momentum
             actual_main_voltage actual_robot_voltage actual_robot_current standard_analog_input0
             standard_analog_input1 standard_analog_output0 standard_analog_output1 io_current
             euromap67_24V_voltage euromap67_24V_current tool_analog_input0 tool_analog_input1 tool_output_current
             tool_temperature tcp_force_scalar payload joint_position_deviation_ratio collision_detection_ratio"""),
    **_names("INT32", "robot_mode safety_mode safety_status tool_output_voltage"),
    "joint_mode": "VECTOR6INT32",
    **_names("VECTOR3D", "actual_tool_accelerometer elbow_position elbow_velocity payload_cog"),
    **_names("UINT32", """runtime_state robot_status_bits safety_status_bits analog_io_types euromap67_input_bits
             euromap67_output_bits tool_mode tool_analog_input_types output_bit_registers0_to_31
             output_bit_registers32_to_63 input_bit_registers0_to_31 input_bit_registers32_to_63
             script_control_line time_scale_source"""),
    **_names("UINT8", "tool_output_mode tool_digital_output0_mode tool_digital_output1_mode"),
}

# Client → controller (inputs).
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    **_names("UINT8", """standard_digital_output_mask standard_digital_output configurable_digital_output_mask
             configurable_digital_output tool_digital_output_mask tool_digital_output standard_analog_output_mask
             standard_analog_output_type"""),
    **_names("DOUBLE", "standard_analog_output_0 standard_analog_output_1"),
    **_names("UINT32", "input_bit_registers0_to_31 input_bit_registers32_to_63"),
    "external_force_torque": "VECTOR6D",
}

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": ("INT32", 0, 47), "double": ("DOUBLE", 0, 47), "bit": ("BOOL", 64, 127)}


def register_type(name: str) -> str | None:
    """`input_int_register_7` → INT32, … ; None when `name` is not a general-purpose register."""
    m = _REGISTER.match(name)
    if not m:
        return None
    typ, lo, hi = _REGISTER_TYPES[m.group(2)]
    return typ if lo <= int(m.group(3)) <= hi else None


def output_type(name: str) -> str:
    """The type of a variable the client may *read* (every input is also readable)."""
    return OUTPUT_TYPES.get(name) or INPUT_TYPES.get(name) or register_type(name) or NOT_FOUND


def input_type(name: str) -> str:
    """The type of a variable the client may *write*; output registers are not writable."""
    if name.startswith("output_"):
        return NOT_FOUND
    return INPUT_TYPES.get(name) or register_type(name) or NOT_FOUND


def zero_of(typ: str):
    n = VECTOR_LENGTH.get(typ)
    if n:
        return (0.0,) * n if typ.endswith("D") else (0,) * n
    return False if typ == "BOOL" else 0.0 if typ == "DOUBLE" else 0


# ------------------------------------------------------------------------------------------ framing
def packet(kind: int, payload: bytes = b"") -> bytes:
    size = HEADER.size + len(payload)
    if size > MAX_PACKET:
        raise ValueError(f"RTDE packet of {size} bytes is too large")
    return HEADER.pack(size, kind) + payload


class PacketReader:
    """Feed it received bytes; iterate whole (type, payload) packets out of it."""

    def __init__(self):
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self._buf += data
        out = []
        while len(self._buf) >= HEADER.size:
            size, kind = HEADER.unpack_from(self._buf)
            if size < HEADER.size:
                raise ValueError(f"RTDE packet header announces {size} bytes")
            if len(self._buf) < size:
                break
            out.append((kind, bytes(self._buf[HEADER.size:size])))
            del self._buf[:size]
        return out


# ------------------------------------------------------------------------------------------ recipes
@dataclass(frozen=True)
class Recipe:
    """An ordered list of variables with their UR types; packs/unpacks the payload after the recipe id."""

    id: int
    names: tuple[str, ...]
    types: tuple[str, ...]

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct(">" + "".join(FORMATS[t] for t in self.types))

    def pack(self, values: dict) -> bytes:
        flat = []
        for name, typ in zip(self.names, self.types):
            v = values.get(name)
            if v is None:
                v = zero_of(typ)
            if typ in VECTOR_LENGTH:
                flat.extend(v)
            else:
                flat.append(v)
        return struct.pack(">B", self.id) + self.struct.pack(*flat)

    def unpack(self, payload: bytes) -> dict:
        """`payload` is what follows the recipe id byte."""
        flat = self.struct.unpack(payload[:self.struct.size])
        out, i = {}, 0
        for name, typ in zip(self.names, self.types):
            n = VECTOR_LENGTH.get(typ)
            if n:
                out[name] = tuple(flat[i:i + n])
                i += n
            else:
                out[name] = flat[i]
                i += 1
        return out


def parse_names(payload: bytes) -> list[str]:
    """'a,b,c,' → ['a', 'b', 'c'] (the client ends the list with a comma)."""
    return [n for n in payload.decode("ascii", "replace").strip("\x00").split(",") if n]


# ------------------------------------------------------------------------------------------ replies
def reply_protocol_version(accepted: bool = True) -> bytes:
    return packet(REQUEST_PROTOCOL_VERSION, struct.pack(">B", 1 if accepted else 0))


def reply_controller_version(major: int, minor: int, bugfix: int, build: int) -> bytes:
    return packet(GET_URCONTROL_VERSION, struct.pack(">IIII", major, minor, bugfix, build))


def reply_setup(kind: int, recipe_id: int, types: list[str]) -> bytes:
    return packet(kind, struct.pack(">B", recipe_id) + ",".join(types).encode("ascii"))


def reply_success(kind: int, ok: bool = True) -> bytes:
    return packet(kind, struct.pack(">B", 1 if ok else 0))


def data_package(recipe: Recipe, values: dict) -> bytes:
    return packet(DATA_PACKAGE, recipe.pack(values))


def parse_output_setup(payload: bytes) -> tuple[float, list[str]]:
    (frequency,) = struct.unpack_from(">d", payload)
    return frequency, parse_names(payload[8:])
