"""Arm and MAV_CMD_NAV_TAKEOFF with PX4's own controller, wait until it holds at altitude."""
import sys, time
from pymavlink import mavutil
port = int(sys.argv[1]); alt = float(sys.argv[2]) if len(sys.argv) > 2 else 2.5
sets = [a.split("=") for a in sys.argv[3:]]
m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=252, source_component=191)
hb = m.wait_heartbeat(timeout=20)
print("hb from", m.target_system, m.target_component, flush=True)
t0 = time.time()
# wait for a position estimate
while time.time() - t0 < 40:
    msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
    if msg is not None: break
for k, v in sets:
    m.mav.param_set_send(m.target_system, m.target_component, k.encode(), float(v), 9)
    r = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
    print("param", k, "->", None if r is None else (r.param_id, r.param_value), flush=True)
time.sleep(2)
def cmd(c, *p):
    p = list(p) + [0] * (7 - len(p))
    m.mav.command_long_send(m.target_system, m.target_component, c, 0, *p)
    a = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
    return None if a is None else a.result
if alt <= 0:
    sys.exit(0)
for i in range(10):
    r = cmd(400, 1)
    print("arm ack", r, flush=True)
    if r == 0: break
    time.sleep(1)
r = cmd(22, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
print("takeoff ack", r, flush=True)
t0 = time.time(); z = 0
while time.time() - t0 < 25:
    msg = m.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=1)
    if msg is None: continue
    if msg.get_type() == "STATUSTEXT": print("STATUSTEXT", msg.severity, msg.text, flush=True)
    if msg.get_type() == "LOCAL_POSITION_NED":
        z = msg.z
        if abs(msg.vz) < 0.05 and -z > alt - 0.3 and time.time() - t0 > 6: break
print(f"at z={z:.2f} after {time.time()-t0:.1f}s", flush=True)
time.sleep(1)
