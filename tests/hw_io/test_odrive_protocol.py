"""The CANSimple layout of chairpilot.hw_io.odrive_protocol, checked against DBC descriptions.

Two independent oracles, decoded with cantools (never with our code):

* a DBC written here from the vendor's published CANSimple message table (command ids, start
  byte, type, width of every signal; little endian; 0.5's and 0.6's heartbeat each), always;
* the vendor's own DBC file (``tools/odrive-cansimple.dbc`` of the vendor's firmware repository,
  0.5.6; a 0.6 one when available), in the directory named by ``CHAIRPILOT_ODRIVE_DBC_DIR``. It
  is not shipped with the project (it is the vendor's file, not ours); the test skips without it.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import pytest

from chairpilot.hw_io import odrive_protocol as op
from chairpilot.hw_io.errors import ProtocolError

cantools = pytest.importorskip("cantools")


# Written from the vendor's CANSimple table: cmd id, direction, signal, start bit, length,
# signedness; floats are IEEE 754 float32 (SIG_VALTYPE_ 1). Frame ids are the command ids
# (node 0); the node lives in the upper 6 bits of the 11-bit id.
_COMMON = """
BO_ 7 Set_Axis_State: 8 Host
 SG_ Axis_Requested_State : 0|32@1+ (1,0) [0|0] "" Axis

BO_ 9 Get_Encoder_Estimates: 8 Axis
 SG_ Pos_Estimate : 0|32@1- (1,0) [0|0] "turn" Host
 SG_ Vel_Estimate : 32|32@1- (1,0) [0|0] "turn/s" Host

BO_ 11 Set_Controller_Mode: 8 Host
 SG_ Control_Mode : 0|32@1+ (1,0) [0|0] "" Axis
 SG_ Input_Mode : 32|32@1+ (1,0) [0|0] "" Axis

BO_ 13 Set_Input_Vel: 8 Host
 SG_ Input_Vel : 0|32@1- (1,0) [0|0] "turn/s" Axis
 SG_ Input_Torque_FF : 32|32@1- (1,0) [0|0] "Nm" Axis
"""
_FLOATS = """
SIG_VALTYPE_ 9 Pos_Estimate : 1;
SIG_VALTYPE_ 9 Vel_Estimate : 1;
SIG_VALTYPE_ 13 Input_Vel : 1;
SIG_VALTYPE_ 13 Input_Torque_FF : 1;
"""
_HEADER = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: Host Axis\n'
DBC = {
    "0.5": _HEADER + """
BO_ 1 Heartbeat: 8 Axis
 SG_ Axis_Error : 0|32@1+ (1,0) [0|0] "" Host
 SG_ Axis_State : 32|8@1+ (1,0) [0|0] "" Host
 SG_ Motor_Error_Flag : 40|1@1+ (1,0) [0|0] "" Host
 SG_ Encoder_Error_Flag : 48|1@1+ (1,0) [0|0] "" Host
 SG_ Controller_Error_Flag : 56|1@1+ (1,0) [0|0] "" Host
 SG_ Trajectory_Done_Flag : 63|1@1+ (1,0) [0|0] "" Host

BO_ 24 Clear_Errors: 0 Host
""" + _COMMON + _FLOATS,
    "0.6": _HEADER + """
BO_ 1 Heartbeat: 8 Axis
 SG_ Axis_Error : 0|32@1+ (1,0) [0|0] "" Host
 SG_ Axis_State : 32|8@1+ (1,0) [0|0] "" Host
 SG_ Procedure_Result : 40|8@1+ (1,0) [0|0] "" Host
 SG_ Trajectory_Done_Flag : 48|1@1+ (1,0) [0|0] "" Host

BO_ 4 RxSdo: 8 Host
 SG_ Opcode : 0|8@1+ (1,0) [0|0] "" Axis
 SG_ Endpoint_ID : 8|16@1+ (1,0) [0|0] "" Axis
 SG_ Reserved : 24|8@1+ (1,0) [0|0] "" Axis
 SG_ Value : 32|32@1+ (1,0) [0|0] "" Axis

BO_ 5 TxSdo: 8 Axis
 SG_ Reserved0 : 0|8@1+ (1,0) [0|0] "" Host
 SG_ Endpoint_ID : 8|16@1+ (1,0) [0|0] "" Host
 SG_ Reserved1 : 24|8@1+ (1,0) [0|0] "" Host
 SG_ Value : 32|32@1+ (1,0) [0|0] "" Host

BO_ 24 Clear_Errors: 1 Host
 SG_ Identify : 0|8@1+ (1,0) [0|0] "" Axis
""" + _COMMON + _FLOATS,
}


@pytest.fixture(scope="module", params=["0.5", "0.6"])
def table(request):
    return request.param, cantools.database.load_string(DBC[request.param], database_format="dbc")


def _decode(db, frame: op.CanFrame, node: int) -> dict:
    assert frame.arbitration_id >> 5 == node and not frame.is_remote
    msg = db.get_message_by_frame_id(frame.arbitration_id & 0x1F)
    assert len(frame.data) == msg.length, msg.name
    return msg.decode(frame.data, decode_choices=False) if msg.signals else {}


@pytest.mark.parametrize("node", [0, 1, 5, 63])
def test_host_frames_decode_as_the_table_says(table, node):
    fw, db = table
    assert _decode(db, op.encode_set_axis_state(node, op.AxisState.CLOSED_LOOP_CONTROL),
                   node) == {"Axis_Requested_State": 8}
    assert _decode(db, op.encode_set_controller_mode(node, op.ControlMode.VELOCITY_CONTROL,
                                                     op.InputMode.PASSTHROUGH), node) == {
        "Control_Mode": 2, "Input_Mode": 1}
    got = _decode(db, op.encode_set_input_vel(node, -2.5, 0.25), node)
    assert got == {"Input_Vel": -2.5, "Input_Torque_FF": 0.25}
    got = _decode(db, op.encode_set_input_vel(node, 1.0 / 3.0), node)
    assert got["Input_Vel"] == pytest.approx(1.0 / 3.0, rel=1e-7) and got["Input_Torque_FF"] == 0
    clear = op.encode_clear_errors(node, fw)
    assert clear.arbitration_id == node << 5 | 0x18
    assert _decode(db, clear, node) == ({} if fw == "0.5" else {"Identify": 0})


def test_sdo_read_request_decodes_as_the_06_table_says():
    db = cantools.database.load_string(DBC["0.6"], database_format="dbc")
    got = _decode(db, op.encode_sdo_read(3, 0x1234), 3)
    assert got == {"Opcode": 0, "Endpoint_ID": 0x1234, "Reserved": 0, "Value": 0}
    data = db.get_message_by_name("TxSdo").encode(
        {"Reserved0": 0, "Endpoint_ID": 417, "Reserved1": 0,
         "Value": struct.unpack("<I", struct.pack("<f", 0.08))[0]})
    reply = op.decode_sdo_reply(data)
    assert reply.endpoint_id == 417 and reply.as_float() == pytest.approx(0.08, rel=1e-7)


@pytest.mark.parametrize("error,state,done", [(0, 1, False), (0x800, 8, True),
                                              (0x01000000, 8, False), (0xFFFFFFFF, 14, True)])
def test_heartbeats_from_the_table_decode(table, error, state, done):
    fw, db = table
    msg = db.get_message_by_name("Heartbeat")
    extra = ({"Motor_Error_Flag": 1, "Encoder_Error_Flag": 0, "Controller_Error_Flag": 1}
             if fw == "0.5" else {"Procedure_Result": 3})
    data = msg.encode({"Axis_Error": error, "Axis_State": state,
                       "Trajectory_Done_Flag": int(done), **extra})
    hb = op.decode_heartbeat(data, fw)
    assert (hb.axis_error, hb.axis_state, hb.trajectory_done) == (error, state, done)
    if fw == "0.5":
        assert (hb.motor_error_flag, hb.encoder_error_flag, hb.controller_error_flag) == (
            True, False, True) and hb.procedure_result is None
    else:
        assert hb.procedure_result == 3 and hb.motor_error_flag is None


def test_the_two_heartbeat_layouts_differ_where_the_firmware_does():
    """The same bytes mean different things: a 0.5 client reading 0.6 would see flags."""
    data = bytes([0, 0, 0, 1, 8, 2, 1, 0])  # 0.6: WATCHDOG, CLOSED_LOOP, result 2, traj done
    hb6 = op.decode_heartbeat(data, "0.6")
    hb5 = op.decode_heartbeat(data, "0.5")
    assert hb6.axis_error == op.WATCHDOG_EXPIRED["0.6"] and hb6.trajectory_done
    assert hb6.procedure_result == 2
    assert not hb5.trajectory_done and not hb5.motor_error_flag and hb5.encoder_error_flag


def test_encoder_estimates_from_the_table_decode(table):
    _, db = table
    data = db.get_message_by_name("Get_Encoder_Estimates").encode(
        {"Pos_Estimate": -1234.5, "Vel_Estimate": 0.125})
    est = op.decode_encoder_estimates(data)
    assert (est.pos_estimate, est.vel_estimate) == (-1234.5, 0.125)


def test_vendor_examples():
    """The vendor's worked id example (axis 1, command 0x0C -> 0x2C) and a float32 vector."""
    assert op.arbitration_id(1, 0x0C) == 0x2C
    f = op.encode_set_input_vel(1, -2.5, 0.25)
    assert f.arbitration_id == 0x2D and f.data == bytes.fromhex("000020c00000803e")
    assert op.split_id(0x2D) == (1, 0x0D)


def test_error_codes_and_names():
    assert op.WATCHDOG_EXPIRED == {"0.5": 0x800, "0.6": 0x01000000}
    assert op.AXIS_ERRORS["0.5"][0x800] == "WATCHDOG_TIMER_EXPIRED"
    assert op.AXIS_ERRORS["0.6"][0x01000000] == "WATCHDOG_TIMER_EXPIRED"
    assert op.error_names(0, "0.6") == "NONE"
    assert op.error_names(0x20 | 0x01000000, "0.6") == (
        "DRV_FAULT|WATCHDOG_TIMER_EXPIRED (0x01000020)")
    assert op.error_names(0x40, "0.5") == "MOTOR_FAILED (0x00000040)"
    assert op.error_names(0x4, "0.5") == "BIT2 (0x00000004)"
    assert op.state_name(8) == "CLOSED_LOOP_CONTROL" and op.state_name(99) == "STATE_99"
    # as the vendor's Python package names them (odrive 0.6.11, odrive.enums): the bit of a
    # current command beyond the limits, and the calibration states of newer firmware
    assert op.error_names(0x20000, "0.6") == "REQUESTED_CURRENT_TOO_HIGH (0x00020000)"
    assert op.state_name(15) == "HARMONIC_CALIBRATION"
    assert op.state_name(16) == "HARMONIC_CALIBRATION_COMMUTATION"


@pytest.mark.parametrize("bad", [
    lambda: op.arbitration_id(64, 1), lambda: op.arbitration_id(-1, 1),
    lambda: op.arbitration_id(True, 1), lambda: op.arbitration_id(0, 32),
    lambda: op.encode_set_input_vel(0, math.nan), lambda: op.encode_set_input_vel(0, math.inf),
    lambda: op.encode_set_input_vel(0, 1e39), lambda: op.encode_sdo_read(0, 0),
    lambda: op.encode_clear_errors(0, "0.4"), lambda: op.decode_heartbeat(b"\0" * 8, "0.7"),
    lambda: op.decode_heartbeat(b"\0" * 6, "0.6"), lambda: op.decode_heartbeat(b"\0" * 7, "0.5"),
    lambda: op.decode_encoder_estimates(b"\0" * 7), lambda: op.decode_sdo_reply(b""),
])
def test_bad_values_and_short_frames_are_refused(bad):
    with pytest.raises(ProtocolError):
        bad()


# ---------------------------------------------------------------------------- vendor DBC


def _vendor_dir() -> Path | None:
    env = os.environ.get("CHAIRPILOT_ODRIVE_DBC_DIR")
    d = Path(env) if env else None
    return d if d is not None and d.is_dir() and any(d.glob("*.dbc")) else None


def _vendor_dbcs() -> dict[str, object]:
    d = _vendor_dir()
    if d is None:
        pytest.skip("the vendor's odrive-cansimple DBC is not on this machine (set "
                    "CHAIRPILOT_ODRIVE_DBC_DIR to the directory holding it)")
    out = {}
    for path in sorted(d.glob("*.dbc")):
        db = cantools.database.load_file(str(path), strict=False)
        fw = "0.6" if str(db.version or "").startswith("0.6") else "0.5"
        out[fw] = db
    return out


def test_layout_matches_the_vendor_dbc():
    for fw, db in _vendor_dbcs().items():
        for node in range(8):
            def msg(name: str):
                return db.get_message_by_name(f"Axis{node}_{name}")

            for name, cmd in (("Heartbeat", op.Cmd.HEARTBEAT),
                              ("Set_Axis_State", op.Cmd.SET_AXIS_STATE),
                              ("Get_Encoder_Estimates", op.Cmd.GET_ENCODER_ESTIMATES),
                              ("Set_Controller_Mode", op.Cmd.SET_CONTROLLER_MODE),
                              ("Set_Input_Vel", op.Cmd.SET_INPUT_VEL),
                              ("Clear_Errors", op.Cmd.CLEAR_ERRORS)):
                assert msg(name).frame_id == op.arbitration_id(node, cmd), (fw, name)
            for frame, want in (
                    (op.encode_set_axis_state(node, 8), {"Axis_Requested_State": 8}),
                    (op.encode_set_controller_mode(node, 2, 1),
                     {"Control_Mode": 2, "Input_Mode": 1}),
                    (op.encode_set_input_vel(node, -2.5, 0.25),
                     {"Input_Vel": -2.5, "Input_Torque_FF": 0.25})):
                m = db.get_message_by_frame_id(frame.arbitration_id)
                assert len(frame.data) == m.length, m.name
                assert m.decode(frame.data, decode_choices=False) == want, m.name
            assert len(op.encode_clear_errors(node, fw).data) == msg("Clear_Errors").length
            hb = msg("Heartbeat")
            values = {s.name: 0 for s in hb.signals}
            values.update(Axis_Error=op.WATCHDOG_EXPIRED[fw] | 1, Axis_State=8,
                          Trajectory_Done_Flag=1)
            got = op.decode_heartbeat(hb.encode(values), fw)
            assert (got.axis_error, got.axis_state, got.trajectory_done) == (
                op.WATCHDOG_EXPIRED[fw] | 1, 8, True)
            est = msg("Get_Encoder_Estimates").encode({"Pos_Estimate": 12.25,
                                                       "Vel_Estimate": -0.5})
            e = op.decode_encoder_estimates(est)
            assert (e.pos_estimate, e.vel_estimate) == (12.25, -0.5)
        choices = db.get_message_by_name("Axis0_Heartbeat").get_signal_by_name(
            "Axis_Error").choices
        vendor = {int(k): str(v) for k, v in choices.items() if int(k)}
        assert vendor == op.AXIS_ERRORS[fw], fw
