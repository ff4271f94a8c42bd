import sys, numpy as np
sys.path.insert(0, __import__("os").environ.get("PYULOG_PATH", "/tmp/px4probe/pylib"))  # pyulog (pip install --target)
from pyulog import ULog
u = ULog(sys.argv[1]); t_from = float(sys.argv[2]); t_to = float(sys.argv[3]) if len(sys.argv) > 3 else 1e9
D = {d.name: d.data for d in u.data_list}
lp = D["vehicle_local_position"]; gp = D["vehicle_local_position_groundtruth"]; a = D["vehicle_attitude"]; g = D["vehicle_attitude_groundtruth"]
t = lp["timestamp"]; sel = (t > t_from * 1e6) & (t < t_to * 1e6); t = t[sel]
def I(d, k): return np.interp(t, d["timestamp"], d[k])
ep = np.stack([I(lp, k) for k in "xyz"], 1); gpp = np.stack([I(gp, k) for k in "xyz"], 1)
ev = np.stack([I(lp, k) for k in ("vx", "vy", "vz")], 1); gv = np.stack([I(gp, k) for k in ("vx", "vy", "vz")], 1)
def eul(d):
    w, x, y, z = [np.interp(t, d["timestamp"], d[f"q[{k}]"]) for k in range(4)]
    return np.degrees(np.stack([np.arctan2(2*(w*x+y*z), 1-2*(x*x+y*y)), np.arcsin(np.clip(2*(w*y-z*x), -1, 1)), np.unwrap(np.arctan2(2*(w*z+x*y), 1-2*(y*y+z*z)))], 1))
ea, ga = eul(a), eul(g)
off = (ep - gpp); off -= off.mean(0)
print(f"window {t_from}-{t_to} s, n={len(t)}")
print("EKF pos - gt (minus mean) rms xyz", np.sqrt((off**2).mean(0)).round(3), " mean offset", (ep - gpp).mean(0).round(3))
print("EKF vel - gt rms xyz", np.sqrt(((ev - gv)**2).mean(0)).round(3), " max", np.abs(ev - gv).max(0).round(3))
print("EKF att - gt (deg) rms r,p,y", np.sqrt(((ea - ga)**2).mean(0)).round(2), " max", np.abs(ea - ga).max(0).round(2))
if "vehicle_local_position_setpoint" in D:
    sp = D["vehicle_local_position_setpoint"]
    spx = np.stack([np.interp(t, sp["timestamp"], sp[k]) for k in "xyz"], 1)
    e = ep - spx
    print("PX4's own: EKF pos - setpoint rms", np.sqrt((e**2).mean(0)).round(3), " gt - setpoint rms", np.sqrt(((gpp - spx - (ep-gpp).mean(0))**2).mean(0)).round(3))
# velocity consistency: d/dt EKF pos vs EKF vel over 1 s windows
dt = np.diff(t) * 1e-6
k = max(1, int(1.0 / np.median(dt)))
dp = (ep[k:] - ep[:-k]) / ((t[k:] - t[:-k])[:, None] * 1e-6); vm = np.array([ev[i:i+k].mean(0) for i in range(len(ev) - k)])
print("EKF: |d(pos)/dt - mean vel| over 1 s, rms xyz", np.sqrt(((dp - vm)**2).mean(0)).round(3), " (gt:", np.sqrt((((gpp[k:] - gpp[:-k]) / ((t[k:] - t[:-k])[:, None] * 1e-6) - np.array([gv[i:i+k].mean(0) for i in range(len(gv) - k)]))**2).mean(0)).round(3), ")")
