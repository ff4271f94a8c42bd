"""ROS 2 interop (offboard.bus.ros2 and bus.ros2): the RIHS01 type hash against published values,
the hand-written CDR encoder against rosbags' serializer and deserializer, the frame
conversion against scipy, the key and token strings against rmw_zenoh's documented examples,
and over loopback a FlightBus publishing Odometry on the rmw_zenoh key (explicit
tcp/127.0.0.1 endpoints, multicast scouting off, every session closed, bounded waits).

No ROS 2 and no rmw_zenoh run here: what is checked is the format, not a ROS 2 node."""

from __future__ import annotations

import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from offboard.bus import ros2 as R
from offboard.core.types import VehicleState

from conftest import REPO

CONFIG = str(REPO / "config" / "default.yaml")

# the type hashes that rosidl_generator_c writes into a generated *__description.c (the
# *_EXPECTED_HASH constants of a ROS 2 build that references nav_msgs/msg/Odometry)
PUBLISHED_HASHES = {
    "builtin_interfaces/msg/Time": "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    "geometry_msgs/msg/Point": "6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
    "geometry_msgs/msg/Pose": "d501954e9476cea2996984e812054b68026ae0bfae789d9a10b23daf35cc90fa",
    "geometry_msgs/msg/PoseWithCovariance": "9a7c0fd234b7f45c6098745ecccd773ca1085670e64107135397aee31c02e1bb",
    "geometry_msgs/msg/Quaternion": "8a765f66778c8ff7c8ab94afcc590a2ed5325a1d9a076ffff38fbce36f458684",
    "geometry_msgs/msg/Twist": "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistWithCovariance": "49f574f033f095d8b6cd1beaca5ca7925e296e84af1716d16c89d38b059c8c18",
    "geometry_msgs/msg/Vector3": "cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
    "nav_msgs/msg/Odometry": "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "std_msgs/msg/Header": "f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
}
# rmw_zenoh docs/design.md's examples
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"


def _states(n=20, seed=3):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        out.append(VehicleState(float(rng.uniform(0, 5000)), rng.normal(size=3) * 20, rng.normal(size=3) * 3,
                                q, rng.normal(size=3)))
    return out


# =========================================================================================
# The type hash
# =========================================================================================

def test_type_hash_per_rep2011_equals_the_published_hashes():
    for name, digest in PUBLISHED_HASHES.items():
        assert R.type_hash(name) == "RIHS01_" + digest, name
    assert R.ODOMETRY_TYPE_HASH == R.type_hash(R.ODOMETRY)
    refs = [t["type_name"] for t in R.type_description(R.ODOMETRY)["referenced_type_descriptions"]]
    assert refs == sorted(PUBLISHED_HASHES.keys() - {R.ODOMETRY})


def test_type_hash_equals_rosbags():
    typesys = pytest.importorskip("rosbags.typesys")
    for store in ("ROS2_IRON", "ROS2_JAZZY", "ROS2_KILTED"):
        if hasattr(typesys.Stores, store):
            ts = typesys.get_typestore(getattr(typesys.Stores, store))
            for name in PUBLISHED_HASHES:
                assert ts.hash_rihs01(name) == R.type_hash(name), (store, name)


# =========================================================================================
# CDR
# =========================================================================================

@pytest.mark.parametrize("frame_id,child", [("map", "base_link"), ("", "b"), ("world_enu", "v1/base_link"),
                                            ("odom", "base_link_with_a_longer_name")])
def test_hand_written_cdr_equals_rosbags_and_decodes(frame_id, child):
    typesys = pytest.importorskip("rosbags.typesys")
    ts = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    for st in _states():
        m = R.odometry(st, frame_id, child)
        raw = R.encode_odometry(m)
        assert raw[:4] == b"\x00\x01\x00\x00"  # little-endian plain CDR
        assert raw == bytes(ts.serialize_cdr(R.rosbags_message(m, ts), R.ODOMETRY))
        msg = ts.deserialize_cdr(raw, R.ODOMETRY)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == m["stamp"]
        assert msg.header.frame_id == frame_id and msg.child_frame_id == child
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        np.testing.assert_array_equal([p.x, p.y, p.z], m["position"])
        np.testing.assert_array_equal([o.x, o.y, o.z, o.w], m["orientation_xyzw"])
        tw = msg.twist.twist
        np.testing.assert_array_equal([tw.linear.x, tw.linear.y, tw.linear.z], m["linear"])
        np.testing.assert_array_equal([tw.angular.x, tw.angular.y, tw.angular.z], m["angular"])
        assert not msg.pose.covariance.any() and not msg.twist.covariance.any()
        assert len(msg.pose.covariance) == 36 and len(msg.twist.covariance) == 36


def test_encoder_picks_rosbags_when_installed_and_both_give_the_same_bytes():
    pytest.importorskip("rosbags")
    st = _states(1)[0]
    a, b = R.OdometryEncoder(use_rosbags=True), R.OdometryEncoder(use_rosbags=False)
    assert R.OdometryEncoder().backend == "rosbags" and a.backend == "rosbags" and b.backend == "builtin"
    assert a(st) == b(st)


def test_known_bytes_of_a_small_message():
    """The layout by hand: stamp, two strings with padding, then 8-aligned doubles."""
    st = VehicleState(1.5, np.array([1.0, 2.0, -3.0]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    raw = R.encode_odometry(R.odometry(st, "m", "bl"))
    body = raw[4:]
    assert body[:8] == (1).to_bytes(4, "little") + (500_000_000).to_bytes(4, "little")
    assert body[8:14] == b"\x02\x00\x00\x00m\x00" and body[14:16] == b"\x00\x00"  # pad to 4
    assert body[16:23] == b"\x03\x00\x00\x00bl\x00" and body[23:24] == b"\x00"  # pad to 8
    assert np.frombuffer(body[24:48], "<f8").tolist() == [2.0, 1.0, 3.0]  # ENU
    assert len(body) == 24 + 8 * (3 + 4 + 36 + 6 + 36)


# =========================================================================================
# Frames
# =========================================================================================

ENU_FROM_NED = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
FRD_FROM_FLU = np.diag([1.0, -1, -1])


def test_attitude_enu_flu_against_scipy():
    for st in _states(50):
        r_ned_frd = Rotation.from_quat(st.q_wxyz, scalar_first=True).as_matrix()
        want = ENU_FROM_NED @ r_ned_frd @ FRD_FROM_FLU
        m = R.odometry(st)
        got = Rotation.from_quat(m["orientation_xyzw"]).as_matrix()  # scipy's default order is x, y, z, w
        np.testing.assert_allclose(got, want, atol=1e-12)
        assert abs(np.linalg.norm(m["orientation_xyzw"]) - 1) < 1e-12 and m["orientation_xyzw"][3] >= 0
        # position in ENU; twist in the child frame (FLU), as nav_msgs/Odometry specifies
        np.testing.assert_allclose(m["position"], ENU_FROM_NED @ st.pos_ned_m, atol=1e-12)
        np.testing.assert_allclose(got @ m["linear"], ENU_FROM_NED @ st.vel_ned_m_s, atol=1e-9)
        np.testing.assert_allclose(m["linear"], FRD_FROM_FLU @ r_ned_frd.T @ st.vel_ned_m_s, atol=1e-9)
        np.testing.assert_allclose(m["angular"], FRD_FROM_FLU @ st.rate_frd_rad_s, atol=1e-15)


def test_level_facing_north_is_yaw_plus_90_in_enu():
    st = VehicleState(0.0, np.zeros(3), np.array([1.0, 0, 0]), np.array([1.0, 0, 0, 0]), np.array([0, 0, 0.5]))
    m = R.odometry(st)
    yaw = Rotation.from_quat(m["orientation_xyzw"]).as_euler("ZYX")[0]
    assert yaw == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(m["linear"], [1, 0, 0], atol=1e-15)  # forward
    np.testing.assert_allclose(m["angular"], [0, 0, -0.5])  # yawing right (FRD +r) is -z in FLU


def test_stamp():
    assert R.stamp(12.5) == (12, 500_000_000)
    assert R.stamp(0.0) == (0, 0)
    assert R.stamp(1.9999999999) == (2, 0)
    assert R.stamp(-0.25) == (-1, 750_000_000)


# =========================================================================================
# Keys, tokens, attachment: rmw_zenoh's format
# =========================================================================================

def test_topic_keys_exactly_as_rmw_zenoh_docs():
    assert R.topic_keyexpr(0, "/chatter", "std_msgs/msg/String", STRING_HASH) == \
        "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    assert R.topic_keyexpr(0, R.fully_qualified("/robot1", "chatter"), "std_msgs/msg/String", STRING_HASH) == \
        "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    assert R.topic_keyexpr(2, "/add_two_ints", "example_interfaces/srv/AddTwoInts", ADD_TWO_INTS_HASH) == \
        "2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/" + ADD_TWO_INTS_HASH
    assert R.topic_keyexpr(0, R.fully_qualified("/v1", "odom")) == \
        "0/v1/odom/nav_msgs::msg::dds_::Odometry_/" + R.ODOMETRY_TYPE_HASH
    assert R.fully_qualified("/", "odom") == "/odom" and R.fully_qualified("/v1", "/x/odom") == "/x/odom"


def test_liveliness_tokens_exactly_as_rmw_zenoh_docs():
    assert R.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == \
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert R.publisher_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "/", "talker", "/chatter",
                             "std_msgs/msg/String", STRING_HASH, R.qos_keyexpr(depth=7)) == \
        ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
         + STRING_HASH + "/::,7:,:,:,,")
    # ours: namespace /v1, topic odom, rclcpp's default profile (RELIABLE, VOLATILE, KEEP_LAST 10)
    assert R.publisher_token(0, "abc", 0, 1, "/v1", "offboard", "/v1/odom") == \
        ("@ros2_lv/0/abc/0/1/MP/%/%v1/offboard/%v1%odom/nav_msgs::msg::dds_::Odometry_/"
         + R.ODOMETRY_TYPE_HASH + "/::,10:,:,:,,")
    assert R.node_token(0, "abc", 0, "/fleet/v1", "offboard") == "@ros2_lv/0/abc/0/0/NN/%/%fleet%v1/offboard"
    # qos_to_keyexpr: non-default values only (BEST_EFFORT = 2, TRANSIENT_LOCAL = 1, KEEP_ALL = 2)
    assert R.qos_keyexpr(R.BEST_EFFORT, R.TRANSIENT_LOCAL, R.KEEP_ALL, 5) == "2:1:2,5:,:,:,,"
    assert R.qos_keyexpr(depth=42) == "::,:,:,:,,"


def test_attachment_is_zenoh_ext_serialisation_of_seq_timestamp_gid():
    from zenoh.ext import Int64, z_serialize

    g = R.gid("@ros2_lv/0/abc/0/1/MP/%/%v1/offboard/%v1%odom/x/y/::,10:,:,:,,")
    assert len(g) == 16
    for seq, ts in [(1, 1_700_000_000_123_456_789), (2**40, 0), (-1, -5)]:
        a = R.attachment(seq, ts, g)
        assert len(a) == 33 and a == z_serialize((Int64(seq), Int64(ts), g)).to_bytes()
        assert R.parse_attachment(a) == (seq, ts, g)
    with pytest.raises(ValueError):
        R.attachment(1, 2, b"short")


def test_ros2_module_does_not_import_zenoh():
    out = subprocess.run([sys.executable, "-c", "import sys, offboard.bus.ros2; print('zenoh' in sys.modules)"],
                         capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


# =========================================================================================
# Config
# =========================================================================================

def test_config_keys_validated_one_line_naming_the_key():
    from offboard.config import ConfigError
    from offboard.flight.params import load_flight_config

    c = load_flight_config(CONFIG, ["bus.ros2.enabled=true", "bus.ros2.namespace=/v1", "bus.ros2.domain_id=7"])
    assert c.bus.ros2.enabled and c.bus.ros2.namespace == "/v1" and c.bus.ros2.domain_id == 7
    assert not load_flight_config(CONFIG).bus.ros2.enabled
    for over, text in [("bus.ros2.namespace=v1", "bus.ros2.namespace: must be an absolute ROS namespace"),
                       ("bus.ros2.namespace=/v1/", "bus.ros2.namespace: must be an absolute ROS namespace"),
                       ("bus.ros2.namespace=/1v", "bus.ros2.namespace: must be an absolute ROS namespace"),
                       ("bus.ros2.topic=od-om", "bus.ros2.topic: must be a ROS topic name"),
                       ("bus.ros2.node_name=a/b", "bus.ros2.node_name: must be a ROS node name"),
                       ("bus.ros2.domain_id=233", "bus.ros2.domain_id: must be <= 232, got 233"),
                       ("bus.ros2.domain_id=-1", "bus.ros2.domain_id: must be >= 0, got -1"),
                       ("bus.ros2.type_hash=RIHS01_xyz", "bus.ros2.type_hash: must be RIHS01_ and 64 hex digits"),
                       ("bus.ros2.enabled=2", "bus.ros2.enabled: must be true or false"),
                       ("bus.ros2.frame=map", "bus.ros2.frame: unknown key")]:
        with pytest.raises(ConfigError) as e:
            load_flight_config(CONFIG, [over])
        assert text in str(e.value) and "\n" not in str(e.value), (over, str(e.value))
    ok = load_flight_config(CONFIG, ["bus.ros2.type_hash=TypeHashNotSupported", "bus.ros2.topic=/x/odom"])
    assert ok.bus.ros2.type_hash == R.HUMBLE_TYPE_HASH


def test_a_bus_namespace_that_is_no_ros_name_is_one_line_before_opening_anything():
    from offboard.bus.zenoh_bus import BusError, FlightBus
    from offboard.flight.params import BusEndpoints, BusParams, BusRos2Params

    p = BusParams(enabled=True, endpoints=BusEndpoints(connect=("tcp/127.0.0.1:1",)),
                  ros2=BusRos2Params(enabled=True))
    with pytest.raises(BusError, match=r"^bus\.ros2\.namespace: unset, and the bus namespace 'fleet/v-1' must be"):
        FlightBus(p, "fleet/v-1", 50.0)


# =========================================================================================
# Over loopback: a running FlightBus, a plain zenoh subscriber on the rmw_zenoh key
# =========================================================================================

@pytest.mark.network
def test_flight_bus_publishes_odometry_on_the_rmw_zenoh_key_with_tokens_and_attachment(router):
    typesys = pytest.importorskip("rosbags.typesys")
    from offboard.bus.zenoh_bus import BusClient, FlightBus, is_put
    from offboard.flight.params import BusEndpoints, BusParams, BusRos2Params

    ts = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    key = "0/v3/odom/nav_msgs::msg::dds_::Odometry_/" + R.ODOMETRY_TYPE_HASH
    params = BusParams(enabled=True, endpoints=BusEndpoints(connect=(router,)), state_rate_hz=50.0,
                       ros2=BusRos2Params(enabled=True, namespace="/v3"))
    client = BusClient(connect=[router])
    bus = None
    try:
        odom = client.subscribe(key, 4096)
        json_state = client.subscribe("fleet/v3/state", 4096)
        tokens = client.liveliness_subscribe("@ros2_lv/0/**")
        logs = []
        bus = FlightBus(params, "fleet/v3", 50.0, logs.append)
        assert bus.ros2.key == key and any(key in line for line in logs)
        zid = str(bus.session.zid())
        want_tokens = {f"@ros2_lv/0/{zid}/0/0/NN/%/%v3/offboard",
                       f"@ros2_lv/0/{zid}/0/1/MP/%/%v3/offboard/%v3%odom/nav_msgs::msg::dds_::Odometry_/"
                       f"{R.ODOMETRY_TYPE_HASH}/::,10:,:,:,,"}
        seen_tokens: set[str] = set()
        deadline = time.monotonic() + 10.0
        while seen_tokens != want_tokens and time.monotonic() < deadline:
            s = tokens.try_recv()
            if s is None:
                time.sleep(0.02)
            elif is_put(s):
                seen_tokens.add(str(s.key_expr))
        assert seen_tokens == want_tokens

        act = SimpleNamespace(phase=SimpleNamespace(value="FLY"))
        stats = SimpleNamespace(cycles=0, overruns=0, stale_cycles=0, sent=0)
        mission = SimpleNamespace(reason=None)
        states = {}
        got = []
        k = 0
        deadline = time.monotonic() + 15.0
        while len(got) < 10 and time.monotonic() < deadline:
            st = _states(1, seed=k)[0]
            st = VehicleState(1000.0 + k * 0.02, st.pos_ned_m, st.vel_ned_m_s, st.q_wxyz, st.rate_frd_rad_s)
            states[R.stamp(st.t_s)] = st
            bus.cycle(k, k * 0.02, st, True, "OFFBOARD", act, None, mission, stats, 0)
            k += 1
            time.sleep(0.02)
            while (s := odom.try_recv()) is not None:
                got.append(s)
        assert len(got) >= 10, len(got)
        seqs = []
        for s in got:
            assert str(s.key_expr) == key
            raw = s.payload.to_bytes()
            msg = ts.deserialize_cdr(raw, R.ODOMETRY)
            st = states[(msg.header.stamp.sec, msg.header.stamp.nanosec)]
            assert raw == R.encode_odometry(R.odometry(st))  # the very bytes of the published state
            p, o = msg.pose.pose.position, msg.pose.pose.orientation
            np.testing.assert_allclose([p.x, p.y, p.z], ENU_FROM_NED @ st.pos_ned_m, atol=1e-12)
            r = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
            r_ned_frd = Rotation.from_quat(st.q_wxyz, scalar_first=True).as_matrix()
            np.testing.assert_allclose(r, ENU_FROM_NED @ r_ned_frd @ FRD_FROM_FLU, atol=1e-12)
            assert msg.header.frame_id == "map" and msg.child_frame_id == "base_link"
            seq, t_ns, g = R.parse_attachment(s.attachment.to_bytes())
            assert g == bus.ros2.gid and abs(t_ns - time.time_ns()) < 30e9
            seqs.append(seq)
        assert seqs == list(range(1, len(seqs) + 1))  # from 1, none skipped
        assert json_state.try_recv() is not None  # the JSON state still goes out beside it
        bus.close()
        bus = None
        deadline = time.monotonic() + 10.0
        gone: set[str] = set()
        while gone != want_tokens and time.monotonic() < deadline:
            s = tokens.try_recv()
            if s is None:
                time.sleep(0.02)
            elif not is_put(s):
                gone.add(str(s.key_expr))
        assert gone == want_tokens  # undeclared on close
    finally:
        if bus is not None:
            bus.close()
        client.close()
