"""pymavlink side of the autopilot interop test (agent/tests/autopilot.rs).

drive ADDR:  act as a ground station: fly the simulated vehicle with pymavlink, trigger a capture.
listen ADDR: act as an ArduCopter in GUIDED mode; record what the aos-sar agent sends.
Each prints one JSON line with what it saw; exits non-zero on timeout.
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink


def drive(addr):
    m = mavutil.mavlink_connection(addr, source_system=255, dialect="ardupilotmega")
    t_end = time.time() + 10
    hb = None
    while hb is None and time.time() < t_end:
        m.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
    if hb is None:
        sys.exit("no heartbeat from the vehicle")
    pos = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
    lat0, lon0, alt0 = pos.lat, pos.lon, pos.alt / 1000.0
    m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 5, -1, 0, 0, 0, 0)
    # About 15 m north.
    target_lat = lat0 + int(15 / 111_200 * 1e7)
    mask = 0b0000_1111_1111_1000
    m.mav.set_position_target_global_int_send(0, 1, 1, mav.MAV_FRAME_GLOBAL, mask, target_lat, lon0, alt0,
                                              0, 0, 0, 0, 0, 0, 0, 0)
    t_end = time.time() + 4
    last = pos
    while time.time() < t_end:
        p = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.5)
        if p is not None:
            last = p
        m.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    moved = (last.lat - lat0) / 1e7 * 111_200
    m.mav.command_long_send(1, 1, mav.MAV_CMD_IMAGE_START_CAPTURE, 0, 0, 0, 1, 7, 0, 0, 0)
    cap = m.recv_match(type="CAMERA_IMAGE_CAPTURED", blocking=True, timeout=5)
    if cap is None:
        sys.exit("no CAMERA_IMAGE_CAPTURED")
    print(json.dumps({"autopilot": hb.autopilot, "moved_m": moved, "captured": cap.image_index}))


def listen(addr):
    m = mavutil.mavlink_connection(addr, source_system=1, source_component=1, dialect="ardupilotmega")
    seen = {}
    t_end = time.time() + 15
    peer = False
    last_send = 0.0
    while time.time() < t_end:
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is not None:
            peer = True
            t = msg.get_type()
            if t == "HEARTBEAT" and msg.get_srcComponent() == mav.MAV_COMP_ID_ONBOARD_COMPUTER:
                seen["heartbeat_type"] = msg.type
            elif t == "SET_POSITION_TARGET_GLOBAL_INT":
                seen["target_lat"] = msg.lat_int / 1e7
                seen["target_alt"] = msg.alt
            elif t == "COMMAND_LONG" and msg.command == mav.MAV_CMD_DO_CHANGE_SPEED:
                seen["speed"] = msg.param2
            elif t == "COMMAND_LONG" and msg.command == mav.MAV_CMD_IMAGE_START_CAPTURE:
                seen["capture_command"] = msg.command
        if peer and time.time() - last_send > 0.2:
            last_send = time.time()
            m.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                 mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED, 4,
                                 mav.MAV_STATE_ACTIVE)
            m.mav.global_position_int_send(1000, 483328000, 143302000, 335000, 35000, 0, 0, 0, 0)
            m.mav.gps_raw_int_send(0, 3, 483328000, 143302000, 335000, 100, 100, 0, 0, 12)
        if len(seen) == 5:
            print(json.dumps(seen))
            return
    sys.exit(f"timed out; saw {seen}")


if __name__ == "__main__":
    {"drive": drive, "listen": listen}[sys.argv[1]](sys.argv[2])
