"""Drives the simulator with unmodified ur_rtde interfaces; prints one JSON line of findings.

Run as its own process by the tests: ur_rtde's receive thread can abort the process it runs
in when the controller goes away, and that must not be pytest's.
"""

from __future__ import annotations

import json
import socket
import sys
import time

import numpy as np

import dashboard_client
import rtde_control
import rtde_io
import rtde_receive


def fault(host: str, cmd: str) -> str:
    with socket.create_connection((host, 30099), timeout=5) as s:
        f = s.makefile("rwb")
        f.write((cmd + "\n").encode())
        f.flush()
        return f.readline().decode().strip()


def main(host: str) -> None:
    out: dict[str, object] = {}
    dash = dashboard_client.DashboardClient(host)
    dash.connect()
    out["dash_connected"] = dash.isConnected()
    out["robotmode"] = dash.robotmode()
    recv = rtde_receive.RTDEReceiveInterface(host)
    time.sleep(0.05)
    q = np.array(recv.getActualQ())
    out["q"] = q.tolist()
    out["tcp"] = list(recv.getActualTCPPose())
    out["robot_mode"], out["safety_mode"] = recv.getRobotMode(), recv.getSafetyMode()
    io = rtde_io.RTDEIOInterface(host)
    io.setStandardDigitalOut(3, True)
    time.sleep(0.05)
    out["dout3"] = recv.getDigitalOutState(3)
    out["din1"] = recv.getDigitalInState(1)
    ctrl = rtde_control.RTDEControlInterface(host)
    out["program_running"] = ctrl.isProgramRunning()
    goal = q.copy()
    goal[0] += 0.2
    out["movej_ok"] = ctrl.moveJ(goal.tolist(), 1.0, 1.4)
    out["movej_error"] = float(np.abs(np.array(recv.getActualQ()) - goal).max())
    start = np.array(recv.getActualQ())
    for i in range(250):
        t0 = ctrl.initPeriod()
        ctrl.servoJ((start + [0.1 * i / 250, 0, 0, 0, 0, 0]).tolist(), 0.0, 0.0, 0.002, 0.1, 300)
        ctrl.waitPeriod(t0)
    ctrl.servoStop(10.0)
    time.sleep(0.3)
    out["servo_error"] = abs(recv.getActualQ()[0] - (start[0] + 0.1))
    s2 = np.array(recv.getActualQ())
    ctrl.speedJ([0.2, 0, 0, 0, 0, 0], 1.0, 0.0)
    time.sleep(0.3)
    ctrl.speedStop(5.0)
    time.sleep(0.2)
    out["speedj_moved"] = float(recv.getActualQ()[0] - s2[0])
    s3 = np.array(recv.getActualQ())
    ctrl.moveJ((s3 + [0.3, 0, 0, 0, 0, 0]).tolist(), 1.0, 1.4, True)  # asynchronous
    time.sleep(0.1)
    ctrl.stopJ(2.0)
    time.sleep(0.3)
    out["stopj_stopped_short"] = float(recv.getActualQ()[0] - s3[0]) < 0.29
    pose = list(recv.getActualTCPPose())
    target = pose.copy()
    target[2] += 0.05
    out["movel_ok"] = ctrl.moveL(target, 0.1, 0.5)
    out["movel_error_m"] = float(np.abs(np.array(recv.getActualTCPPose()[:3]) - target[:3]).max())
    fault(host, "protective_stop")
    time.sleep(0.05)
    out["pstop_seen"] = recv.isProtectiveStopped()
    out["pstop_program_stopped"] = not ctrl.isProgramRunning()
    dash.unlockProtectiveStop()
    time.sleep(0.05)
    out["pstop_released"] = not recv.isProtectiveStopped()
    out["reupload"] = ctrl.reuploadScript()
    time.sleep(0.2)
    out["running_again"] = ctrl.isProgramRunning()
    fault(host, "estop")
    time.sleep(0.05)
    out["estop_seen"] = recv.isEmergencyStopped()
    fault(host, "release")
    ctrl.reuploadScript()
    time.sleep(0.2)
    ctrl.triggerProtectiveStop()
    time.sleep(0.05)
    out["trigger_pstop"] = recv.isProtectiveStopped()
    for x in (ctrl, recv, io):
        x.disconnect()
    dash.disconnect()
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
