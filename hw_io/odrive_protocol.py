"""ODrive CANSimple: the pure encoding and decoding of the messages the ODrive backend uses.

CANSimple frames use 11-bit standard identifiers: ``arbitration_id = node_id << 5 | cmd_id``
(node 0..63, command 0..31). Every multi-byte field is little endian; floats are IEEE 754
float32. The layout below follows the vendor's CANSimple DBC files and protocol tables of the
two firmware generations; ``tests/hw_io/test_odrive_protocol.py`` checks it against a DBC
written from the vendor's table and, where present, against the vendor's own DBC file.

Messages used (both generations unless noted):

========  ======================  =====  ===============================================
cmd id    name                    dir    payload (byte offset: type)
========  ======================  =====  ===============================================
0x01      Heartbeat               axis   0: Axis_Error u32, 4: Axis_State u8, then
                                         0.5: 5.0 Motor_Error_Flag, 6.0 Encoder_Error_Flag,
                                         7.0 Controller_Error_Flag, 7.7 Trajectory_Done_Flag;
                                         0.6: 5: Procedure_Result u8, 6.0 Trajectory_Done_Flag
0x04      RxSdo (0.6)             host   0: Opcode u8 (0 read), 1: Endpoint_ID u16,
                                         3: reserved u8, 4: Value (4 bytes)
0x05      TxSdo (0.6)             axis   0: reserved u8, 1: Endpoint_ID u16, 3: reserved u8,
                                         4: Value (4 bytes)
0x07      Set_Axis_State          host   0: Axis_Requested_State u32 (DLC 8)
0x09      Get_Encoder_Estimates   axis   0: Pos_Estimate f32 [turn], 4: Vel_Estimate f32
                                         [turn/s] (cyclic, ``encoder_rate_ms``)
0x0B      Set_Controller_Mode     host   0: Control_Mode u32, 4: Input_Mode u32
0x0D      Set_Input_Vel           host   0: Input_Vel f32 [turn/s], 4: Input_Torque_FF f32
                                         [Nm]
0x18      Clear_Errors            host   0.5: no payload; 0.6: 0: Identify u8 (0)
========  ======================  =====  ===============================================

Error codes differ between the generations: 0.5's ``axis.error`` (WATCHDOG_TIMER_EXPIRED =
0x800) and 0.6's ODriveError (WATCHDOG_TIMER_EXPIRED = 0x01000000); :func:`error_names` names
the bits of either.

Example
-------
>>> f = encode_set_input_vel(1, -2.5)
>>> hex(f.arbitration_id), f.data.hex()
('0x2d', '000020c000000000')
>>> decode_heartbeat(bytes.fromhex("00000001010000"), "0.6").axis_error == WATCHDOG_EXPIRED["0.6"]
True
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from .errors import ProtocolError

__all__ = ["FIRMWARES", "Cmd", "AxisState", "ControlMode", "InputMode", "CanFrame",
           "Heartbeat", "EncoderEstimates", "SdoReply", "WATCHDOG_EXPIRED", "AXIS_ERRORS",
           "arbitration_id", "split_id", "error_names", "state_name",
           "encode_set_axis_state", "encode_set_controller_mode", "encode_set_input_vel",
           "encode_clear_errors", "encode_sdo_read", "decode_heartbeat",
           "decode_encoder_estimates", "decode_sdo_reply"]

FIRMWARES = ("0.5", "0.6")
MAX_NODE = 0x3F


class Cmd(enum.IntEnum):
    """CANSimple command ids (the low 5 bits of the arbitration id)."""

    HEARTBEAT = 0x01
    RX_SDO = 0x04  # 0.6 (0.5: Get_Encoder_Error)
    TX_SDO = 0x05  # 0.6 (0.5: Get_Sensorless_Error)
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_VEL = 0x0D
    SET_INPUT_TORQUE = 0x0E
    CLEAR_ERRORS = 0x18


class AxisState(enum.IntEnum):
    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    SENSORLESS_CONTROL = 5
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14
    HARMONIC_CALIBRATION = 15
    HARMONIC_CALIBRATION_COMMUTATION = 16


class ControlMode(enum.IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


#: the axis error bits of each generation: 0.5 ``axis.error``, 0.6 ODriveError
AXIS_ERRORS: dict[str, dict[int, str]] = {
    "0.5": {
        0x1: "INVALID_STATE", 0x40: "MOTOR_FAILED", 0x80: "SENSORLESS_ESTIMATOR_FAILED",
        0x100: "ENCODER_FAILED", 0x200: "CONTROLLER_FAILED", 0x800: "WATCHDOG_TIMER_EXPIRED",
        0x1000: "MIN_ENDSTOP_PRESSED", 0x2000: "MAX_ENDSTOP_PRESSED", 0x4000: "ESTOP_REQUESTED",
        0x20000: "HOMING_WITHOUT_ENDSTOP", 0x40000: "OVER_TEMP", 0x80000: "UNKNOWN_POSITION",
    },
    "0.6": {
        0x1: "INITIALIZING", 0x2: "SYSTEM_LEVEL", 0x4: "TIMING_ERROR", 0x8: "MISSING_ESTIMATE",
        0x10: "BAD_CONFIG", 0x20: "DRV_FAULT", 0x40: "MISSING_INPUT",
        0x100: "DC_BUS_OVER_VOLTAGE", 0x200: "DC_BUS_UNDER_VOLTAGE",
        0x400: "DC_BUS_OVER_CURRENT", 0x800: "DC_BUS_OVER_REGEN_CURRENT",
        0x1000: "CURRENT_LIMIT_VIOLATION", 0x2000: "MOTOR_OVER_TEMP",
        0x4000: "INVERTER_OVER_TEMP", 0x8000: "VELOCITY_LIMIT_VIOLATION",
        0x10000: "POSITION_LIMIT_VIOLATION", 0x20000: "REQUESTED_CURRENT_TOO_HIGH",
        0x1000000: "WATCHDOG_TIMER_EXPIRED",
        0x2000000: "ESTOP_REQUESTED", 0x4000000: "SPINOUT_DETECTED",
        0x8000000: "BRAKE_RESISTOR_DISARMED", 0x10000000: "THERMISTOR_DISCONNECTED",
        0x40000000: "CALIBRATION_ERROR",
    },
}

#: the WATCHDOG_TIMER_EXPIRED bit of each generation
WATCHDOG_EXPIRED = {"0.5": 0x800, "0.6": 0x1000000}

_U32 = struct.Struct("<I")
_U32_PAD = struct.Struct("<I4x")
_F32X2 = struct.Struct("<ff")
_U32X2 = struct.Struct("<II")
_SDO = struct.Struct("<BHB4s")


@dataclass(frozen=True)
class CanFrame:
    """One classic CAN frame: 11-bit ``arbitration_id``, up to 8 ``data`` bytes, RTR flag."""

    arbitration_id: int
    data: bytes = b""
    is_remote: bool = False


@dataclass(frozen=True)
class Heartbeat:
    """A decoded heartbeat. ``procedure_result`` is 0.6 only (None on 0.5); the flags of 0.5
    (motor, encoder, controller error) are None on 0.6."""

    axis_error: int
    axis_state: int
    trajectory_done: bool
    procedure_result: int | None = None
    motor_error_flag: bool | None = None
    encoder_error_flag: bool | None = None
    controller_error_flag: bool | None = None


@dataclass(frozen=True)
class EncoderEstimates:
    pos_estimate: float  # [turn] of the motor
    vel_estimate: float  # [turn/s] of the motor


@dataclass(frozen=True)
class SdoReply:
    """A 0.6 TxSdo: the endpoint id and the 4 raw value bytes (decode them by its type)."""

    endpoint_id: int
    value: bytes

    def as_float(self) -> float:
        return struct.unpack("<f", self.value)[0]

    def as_uint(self) -> int:
        return _U32.unpack(self.value)[0]


def _check_firmware(firmware: str) -> str:
    if firmware not in FIRMWARES:
        raise ProtocolError(f"ODrive firmware must be one of {', '.join(FIRMWARES)}, "
                            f"got {firmware!r}")
    return firmware


def arbitration_id(node_id: int, cmd: int) -> int:
    """``node_id << 5 | cmd`` (node 0..63, command 0..31)."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= MAX_NODE:
        raise ProtocolError(f"CANSimple node id must be an integer in 0..{MAX_NODE}, "
                            f"got {node_id!r}")
    if not 0 <= int(cmd) <= 0x1F:
        raise ProtocolError(f"CANSimple command id must be in 0..31, got {cmd!r}")
    return node_id << 5 | int(cmd)


def split_id(arb_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit CANSimple arbitration id."""
    return (arb_id >> 5) & MAX_NODE, arb_id & 0x1F


def error_names(code: int, firmware: str) -> str:
    """The names of the set bits, ``|``-joined, with the hex code; ``NONE`` for 0.

    >>> error_names(0x800, "0.5")
    'WATCHDOG_TIMER_EXPIRED (0x00000800)'
    """
    table = AXIS_ERRORS[_check_firmware(firmware)]
    if code == 0:
        return "NONE"
    names = [table.get(1 << b, f"BIT{b}") for b in range(32) if code >> b & 1]
    return f"{'|'.join(names)} (0x{code:08x})"


def state_name(state: int) -> str:
    try:
        return AxisState(state).name
    except ValueError:
        return f"STATE_{state}"


def _f32(x: float, what: str) -> float:
    x = float(x)
    if not math.isfinite(x) or abs(x) > 3.0e38:
        raise ProtocolError(f"{what} must be a finite float32, got {x!r}")
    return x


def encode_set_axis_state(node_id: int, state: int) -> CanFrame:
    """Request axis ``state``; 8 bytes (the u32 and 4 zero bytes, the DBC's message length)."""
    return CanFrame(arbitration_id(node_id, Cmd.SET_AXIS_STATE), _U32_PAD.pack(int(state)))


def encode_set_controller_mode(node_id: int, control_mode: int, input_mode: int) -> CanFrame:
    return CanFrame(arbitration_id(node_id, Cmd.SET_CONTROLLER_MODE),
                    _U32X2.pack(int(control_mode), int(input_mode)))


def encode_set_input_vel(node_id: int, vel: float, torque_ff: float = 0.0) -> CanFrame:
    """Velocity set-point ``vel`` [motor turn/s] and torque feed-forward [Nm]."""
    return CanFrame(arbitration_id(node_id, Cmd.SET_INPUT_VEL),
                    _F32X2.pack(_f32(vel, "Input_Vel"), _f32(torque_ff, "Input_Torque_FF")))


def encode_clear_errors(node_id: int, firmware: str) -> CanFrame:
    """0.5: an empty frame; 0.6: one byte, Identify = 0."""
    data = b"" if _check_firmware(firmware) == "0.5" else b"\x00"
    return CanFrame(arbitration_id(node_id, Cmd.CLEAR_ERRORS), data)


def encode_sdo_read(node_id: int, endpoint_id: int) -> CanFrame:
    """0.6 RxSdo read request of ``endpoint_id`` (from the firmware's flat_endpoints.json)."""
    if not 0 < int(endpoint_id) <= 0xFFFF:
        raise ProtocolError(f"SDO endpoint id must be in 1..65535, got {endpoint_id!r}")
    return CanFrame(arbitration_id(node_id, Cmd.RX_SDO),
                    _SDO.pack(0, int(endpoint_id), 0, b"\x00" * 4))


def _need(data: bytes, n: int, what: str) -> bytes:
    data = bytes(data)
    if len(data) < n:
        raise ProtocolError(f"{what}: {len(data)} data bytes, expected at least {n}")
    return data


def decode_heartbeat(data: bytes, firmware: str) -> Heartbeat:
    """Decode a heartbeat payload of firmware generation ``firmware`` ("0.5" or "0.6")."""
    fw = _check_firmware(firmware)
    if fw == "0.5":
        d = _need(data, 8, "ODrive 0.5 heartbeat")
        return Heartbeat(axis_error=_U32.unpack_from(d)[0], axis_state=d[4],
                         trajectory_done=bool(d[7] >> 7 & 1),
                         motor_error_flag=bool(d[5] & 1), encoder_error_flag=bool(d[6] & 1),
                         controller_error_flag=bool(d[7] & 1))
    d = _need(data, 7, "ODrive 0.6 heartbeat")
    return Heartbeat(axis_error=_U32.unpack_from(d)[0], axis_state=d[4],
                     procedure_result=d[5], trajectory_done=bool(d[6] & 1))


def decode_encoder_estimates(data: bytes) -> EncoderEstimates:
    pos, vel = _F32X2.unpack_from(_need(data, 8, "ODrive encoder estimates"))
    return EncoderEstimates(pos, vel)


def decode_sdo_reply(data: bytes) -> SdoReply:
    _, endpoint, _, value = _SDO.unpack_from(_need(data, 8, "ODrive TxSdo"))
    return SdoReply(endpoint, value)
