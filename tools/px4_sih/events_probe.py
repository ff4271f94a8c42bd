# PX4_EVENTS_JSON: xz -dc /work/shared/sitl/px4/etc/extras/all_events.json.xz > /tmp/all_events.json
"""Listen to PX4's offboard link: arming refusal, OFFBOARD refusal, then offboard loss.
Decodes EVENT (410) / CURRENT_EVENT_SEQUENCE (411) by hand (not in pymavlink 2.4.50's dialects)."""
import json, struct, sys, time, math
from pymavlink import mavutil
port = int(sys.argv[1])
EV = json.load(open('__import__('os').environ.get('PX4_EVENTS_JSON', '/tmp/all_events.json')'))
def lookup(eid):
    comp = str(eid >> 24); sub = str(eid & 0xFFFFFF)
    c = EV['components'].get(comp, {})
    for g in c.get('event_groups', {}).values():
        if sub in g['events']:
            return g['events'][sub]
    return None
SIZES = {'uint8_t': 1, 'int8_t': 1, 'uint16_t': 2, 'int16_t': 2, 'uint32_t': 4, 'int32_t': 4, 'uint64_t': 8, 'int64_t': 8, 'float': 4}
FMT = {'uint8_t': 'B', 'int8_t': 'b', 'uint16_t': 'H', 'int16_t': 'h', 'uint32_t': 'I', 'int32_t': 'i', 'uint64_t': 'Q', 'int64_t': 'q', 'float': 'f'}
def enum_size(tname):
    for c in EV['components'].values():
        e = c.get('enums', {}).get(tname.split('::')[-1])
        if e: return e['type'], e
    return None, None
def decode_args(ev, raw):
    out, off = [], 0
    for a in ev.get('arguments', []):
        t = a['type']; base, enum = (t, None) if t in SIZES else enum_size(t)
        if base is None: out.append((a['name'], '?')); continue
        v = struct.unpack_from('<' + FMT[base], raw, off)[0]; off += SIZES[base]
        if enum is not None:
            ent = enum.get('entries', {})
            if enum.get('is_bitfield'):
                v = '|'.join(ent[k]['name'] for k in ent if v & int(k)) or '0'
            else:
                v = ent.get(str(v), {}).get('name', v)
        out.append((a['name'], v))
    return out
m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=253, source_component=191)
m.wait_heartbeat(timeout=30); T0 = time.time()
def log(*a): print(f"{time.time()-T0:7.2f}", *a, flush=True)
last_mode = None
def pump(dur, setpoint=None):
    global last_mode
    t_end = time.time() + dur; t_sp = 0
    while time.time() < t_end:
        if setpoint and time.time() - t_sp > 0.05:
            setpoint(); t_sp = time.time()
        msg = m.recv_msg()
        if msg is None: time.sleep(0.002); continue
        typ = msg.get_type()
        if typ == 'HEARTBEAT' and msg.get_srcComponent() == 1:
            mode = (msg.custom_mode >> 16 & 0xFF, msg.custom_mode >> 24 & 0xFF, bool(msg.base_mode & 128))
            if mode != last_mode: log('HEARTBEAT main/sub mode, armed', mode); last_mode = mode
        elif typ == 'STATUSTEXT': log('STATUSTEXT', msg.severity, repr(msg.text))
        elif typ == 'COMMAND_ACK': log('COMMAND_ACK', msg.command, 'result', msg.result, 'target', msg.target_system)
        elif typ.startswith('UNKNOWN_'):
            mid = int(typ.split('_')[1]); raw = bytes(msg.get_msgbuf())
            buf = bytes(msg.data); pl = buf[10:10 + buf[1]] if buf[0] == 0xFD else buf[6:6 + buf[1]]
            if mid == 410:
                pl = pl + bytes(53 - len(pl))  # MAVLink 2 trims trailing zeros
                eid, tms, seq, dcomp, dsys, lv = struct.unpack_from('<IIHBBB', pl, 0); args = pl[13:53]
                ev = lookup(eid)
                txt = ev['message'] if ev else '?'
                log(f"EVENT seq {seq} id 0x{eid:08x} lvl ext {lv & 15} t {tms} ms: {ev['name'] if ev else '?'}: {txt!r} args {decode_args(ev, args) if ev else args[:8].hex()}")
            elif mid == 411:
                pl = pl + bytes(3 - len(pl)); seq, flags = struct.unpack_from('<HB', pl, 0)
                if seq != getattr(pump, 'lastseq', None): log(f"CURRENT_EVENT_SEQUENCE {seq} flags {flags}"); pump.lastseq = seq
def cmd(c, *p):
    p = list(p) + [0] * (7 - len(p)); m.mav.command_long_send(m.target_system, m.target_component, c, 0, *p)
log('--- 1: arm at once (estimator not ready?)'); cmd(400, 1); pump(3)
log('--- 2: switch to OFFBOARD without setpoints (disarmed)'); cmd(176, 1, 6); pump(2)
log('--- 2b: back to HOLD'); cmd(176, 1, 4, 3); pump(8)
log('--- 3: arm + takeoff'); cmd(400, 1); pump(1); cmd(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan); pump(12)
log('--- 3b: switch to OFFBOARD without setpoints (armed, in flight)'); cmd(176, 1 | 128, 6); pump(3)
def hold():  # position setpoint: hold here (type_mask: position only)
    m.mav.set_position_target_local_ned_send(0, m.target_system, m.target_component, 1, 0b110111111000, 0, 0, -2.5, 0, 0, 0, 0, 0, 0, 0, 0)
log('--- 4: stream position setpoints, switch to OFFBOARD'); pump(1.5, hold); cmd(176, 1 | 128, 6); pump(4, hold)
log('--- 5: stop the setpoints (offboard loss)'); pump(12)
log('--- 6: disarm in flight'); cmd(400, 0); pump(3)
