import numpy as np
w = np.logspace(-1, 2.5, 4000); s = 1j * w
J = 0.025; Kt = 2.83  # N m per unit normalised roll torque (0.707 * 4 * 0.2 m * 5 N)
tau_m = 0.05
def lpf2(fc):  # PX4 gyro LPF: 2nd-order Butterworth
    wc = 2 * np.pi * fc; return wc**2 / (s**2 + np.sqrt(2) * wc * s + wc**2)
def lpf1(fc): wc = 2 * np.pi * fc; return wc / (s + wc)
plant = Kt / (tau_m * s + 1) / (J * s + 0.025)  # torque_norm -> rate (KDW 0.025 damping)
G = lpf2(40)  # IMU_GYRO_CUTOFF 40 Hz
def rate_loop(P=0.15, I=0.2, D=0.003, K=1.0, Td=0.004):
    C = K * (P + I / s + D * s * lpf1(20))  # IMU_DGYRO_CUTOFF 20 Hz on the D term
    L = C * plant * G * np.exp(-s * Td)
    return L, (K * (P + I / s)) * plant / (1 + L)  # setpoint -> rate (D on measurement)
def margins(L):
    mag = np.abs(L); ph = np.unwrap(np.angle(L))
    i = np.where(mag < 1)[0][0]; pm = 180 + np.degrees(ph[i])
    return w[i], pm
Lr, T = rate_loop()
wc, pm = margins(Lr); print(f"PX4 rate loop (MC_ROLLRATE P .15 I .2 D .003): crossover {wc:.1f} rad/s, PM {pm:.0f} deg; closed-loop -3dB at {w[np.where(np.abs(T) < 0.707)[0][0]]:.1f} rad/s")
for K in (4.0, 5.0, 7.7, 10.0):
    for delay in (0.01, 0.02, 0.03):
        La = K * T / s * np.exp(-s * delay) * lpf2(40) ** 0
        wc, pm = margins(La)
        S = 1 / (1 + La); pk = np.abs(S).max(); wpk = w[np.argmax(np.abs(S))]
        print(f"attitude gain {K:4.1f} 1/s, extra delay {delay*1e3:3.0f} ms: crossover {wc:5.1f} rad/s, PM {pm:5.1f} deg, sensitivity peak {pk:.2f} at {wpk/2/np.pi:.2f} Hz")
