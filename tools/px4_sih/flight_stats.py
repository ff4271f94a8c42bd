import sys, numpy as np, csv
path = sys.argv[1]; t_settle = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
with open(path) as f:
    r = csv.reader(f); head = next(r); rows = [[float(x) if x not in ("", "nan") else np.nan for x in row] for row in r]
A = np.array(rows); c = {h: A[:, i] for i, h in enumerate(head)}
def eul(w,x,y,z):
    return np.degrees(np.stack([np.arctan2(2*(w*x+y*z), 1-2*(x*x+y*y)), np.arcsin(np.clip(2*(w*y-z*x),-1,1)), np.arctan2(2*(w*z+x*y), 1-2*(y*y+z*z))],1))
fly = (c["phase"] == 5) & (c["new_state"] > 0)
t = c["t"][fly]; sel = t >= t[0] + t_settle
def col(n): return np.stack([c[n + "_" + a][fly][sel] for a in "xyz"], 1)
e = col("e_pos"); q = np.stack([c["q_" + a][fly][sel] for a in "wxyz"], 1); qd = np.stack([c["q_d_" + a][fly][sel] for a in "wxyz"], 1)
E, Ed = eul(*q.T), eul(*qd.T)
ea = col("e_att"); rate = col("rate"); cmd = col("cmd_rate")
tilt = np.degrees(np.arccos(np.clip(1 - 2*(q[:,1]**2 + q[:,2]**2), -1, 1)))
print(f"FLY settled {t[sel][0]:.1f}-{t[sel][-1]:.1f} s ({sel.sum()} states)")
print("pos err rms xyz", np.sqrt((e**2).mean(0)).round(3), "3D rms", round(float(np.sqrt((e**2).sum(1).mean())), 3), "max |e|", round(float(np.linalg.norm(e, axis=1).max()), 3))
print("att err (rpy - rpy_d) mean", (E - Ed).mean(0).round(2), "rms", (E - Ed).std(0).round(2), "deg; |e_att| max", round(float(np.linalg.norm(ea, axis=1).max()), 4), "p99", round(float(np.percentile(np.linalg.norm(ea, axis=1), 99)), 4))
print("tilt mean/max deg", round(float(tilt.mean()), 2), round(float(tilt.max()), 2))
print("cmd_rate rms", cmd.std(0).round(3), "rate rms", rate.std(0).round(3))
sgn = np.sign(cmd[:, 0]); flips = (np.diff(sgn) != 0).sum()
print("cmd roll-rate sign flips per s", round(flips / (t[sel][-1] - t[sel][0]), 1))
dt = c["dt"][fly][sel]; print("dt ms p5/50/95/max", np.percentile(dt * 1e3, [5, 50, 95, 100]).round(1))
print("thrust cmd mean", round(float(np.nanmean(c["cmd_thrust"][fly][sel])), 4), "d_hat mean", col("d_hat").mean(0).round(3))
