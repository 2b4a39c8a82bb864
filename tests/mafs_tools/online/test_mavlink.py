"""MAVLink telemetry in (which message wins for the step, the height and the heading) and
MAVLink links that come back: real pymavlink messages, over real loopback sockets."""

from __future__ import annotations

import itertools
import logging
import math
import socket
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from localization.online import CapturedFrame
from mafs_tools.geo import local_offsets_m
from mafs_tools.online.mavlink import MavlinkMotion, Reading, telemetry_reading

IMAGE = np.zeros((2, 2, 3), np.uint8)
LAT0, LON0 = 60.1700000, 24.9400000


def frame(time_s: float) -> CapturedFrame:
    return CapturedFrame(0, "f", time_s, 0.0, IMAGE)


def wire(message: mavlink2.MAVLink_message) -> bytes:
    """The message as MAVLink 2 bytes from system 1, component 1."""
    return message.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))


def decoded(message: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    """The message packed and parsed again by pymavlink (what a link receives)."""
    parsed = mavlink2.MAVLink(None).parse_buffer(wire(message))
    assert parsed is not None and len(parsed) == 1
    return parsed[0]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def global_position(boot_ms: int, north_m: float, east_m: float, rel_alt_m: float, hdg: float):
    lat = LAT0 + math.degrees(north_m / 6_378_137.0)
    lon = LON0 + math.degrees(east_m / (6_378_137.0 * math.cos(math.radians(LAT0))))
    return mavlink2.MAVLink_global_position_int_message(
        boot_ms, round(lat * 1e7), round(lon * 1e7), 0, round(rel_alt_m * 1000), 0, 0, 0,
        round(hdg * 100),
    )  # fmt: skip


def test_each_message_decodes_to_what_it_says() -> None:
    gpi = telemetry_reading(decoded(global_position(2500, 10.0, 20.0, 123.456, 271.5)))
    assert gpi is not None and gpi.source == "GLOBAL_POSITION_INT" and gpi.boot_s == 2.5
    assert gpi.height_m == pytest.approx(123.456) and gpi.heading_deg == pytest.approx(271.5)
    assert gpi.lat is not None and abs(gpi.lat - (LAT0 + math.degrees(10 / 6_378_137))) < 1e-7
    unknown = telemetry_reading(
        decoded(mavlink2.MAVLink_global_position_int_message(1, 0, 0, 0, 5000, 0, 0, 0, 65535))
    )
    assert unknown is not None and unknown.lat is None and unknown.heading_deg is None
    assert unknown.height_m == 5.0
    hud = telemetry_reading(decoded(mavlink2.MAVLink_vfr_hud_message(12, 11, 359, 40, 88.5, 0)))
    assert hud == Reading("VFR_HUD", None, height_m=88.5, heading_deg=359.0)
    alt = telemetry_reading(
        decoded(mavlink2.MAVLink_altitude_message(3_250_000, 0, 0, 0, 42.25, 0, 0))
    )
    assert alt == Reading("ALTITUDE", 3.25, height_m=42.25)
    unix = telemetry_reading(
        decoded(mavlink2.MAVLink_altitude_message(1_700_000_000_000_000, 0, 0, 0, 1.0, 0, 0))
    )
    assert unix is not None and unix.boot_s is None  # Unix time: placed on arrival
    att = telemetry_reading(decoded(mavlink2.MAVLink_attitude_message(40, 0, 0, -0.5, 0, 0, 0)))
    assert att is not None and att.heading_deg == pytest.approx(math.degrees(-0.5))
    ned = telemetry_reading(
        decoded(mavlink2.MAVLink_local_position_ned_message(40, 1.5, -2.5, -30.0, 0, 0, 0))
    )
    assert ned == Reading("LOCAL_POSITION_NED", 0.04, north_m=1.5, east_m=-2.5, height_m=30.0)


@pytest.fixture
def motion() -> Iterator[MavlinkMotion]:
    """A motion source on a loopback port nothing sends to (readings are recorded)."""
    source = MavlinkMotion(f"udpin:127.0.0.1:{free_port()}", clock="boot", wait_s=0.0,
                           silence_s=60.0)  # fmt: skip
    yield source
    source.close()


def feed(motion: MavlinkMotion, messages: list[mavlink2.MAVLink_message]) -> None:
    for message in messages:
        reading = telemetry_reading(decoded(message))
        assert reading is not None
        motion.record(reading, time.monotonic())


def test_global_position_alone_gives_the_step_the_height_and_the_heading(
    motion: MavlinkMotion,
) -> None:
    feed(motion, [global_position(1000 * t, 3.0 * t, -4.0 * t, 100.0 + 2 * t, 90.0 + t)
                  for t in range(5)])  # fmt: skip
    step = motion.odometry(frame(1.0), frame(3.0))
    assert step is not None and step.east_m is not None and step.north_m is not None
    east, north = local_offsets_m(lon=LON0 - math.degrees(8 / (6_378_137 * math.cos(
        math.radians(LAT0)))), lat=LAT0 + math.degrees(6 / 6_378_137), lon0=LON0, lat0=LAT0)  # fmt: skip
    assert (step.east_m, step.north_m) == pytest.approx((float(east), float(north)), abs=0.02)
    assert step.dalt_m == pytest.approx(4.0, abs=1e-3)
    assert step.dyaw_deg == pytest.approx(2.0)
    assert motion.heading_deg(frame(2.5)) == pytest.approx(92.5)


def test_which_message_wins(motion: MavlinkMotion) -> None:
    messages: list[mavlink2.MAVLink_message] = []
    for t in range(5):
        ms = 1000 * t
        messages += [
            global_position(ms, 1.0 * t, 0.0, 10.0 * t, 45.0),  # height: 10 m/s
            mavlink2.MAVLink_vfr_hud_message(0, 0, 180, 0, 500.0 + 20.0 * t, 0),
            mavlink2.MAVLink_local_position_ned_message(ms, 0.0, 5.0 * t, -3.0 * t, 0, 0, 0),
        ]
    feed(motion, messages)
    step = motion.odometry(frame(1.0), frame(3.0))
    assert step is not None
    # horizontal: LOCAL_POSITION_NED over GLOBAL_POSITION_INT; height: GLOBAL_POSITION_INT's
    # relative_alt over LOCAL_POSITION_NED's z and VFR_HUD's alt; heading: its hdg over VFR_HUD
    assert (step.east_m, step.north_m, step.dalt_m) == pytest.approx((10.0, 0.0, 20.0))
    assert motion.heading_deg(frame(2.0)) == pytest.approx(45.0)
    altitudes = [
        mavlink2.MAVLink_altitude_message(1_000_000 * t, 0, 0, 0, 7.0 * t, 0, 0) for t in range(5)
    ]
    attitudes = [
        mavlink2.MAVLink_attitude_message(1000 * t, 0, 0, math.radians(300), 0, 0, 0)
        for t in range(5)
    ]
    feed(motion, altitudes + attitudes)
    step = motion.odometry(frame(1.0), frame(3.0))
    assert step is not None and step.dalt_m == pytest.approx(14.0)  # ALTITUDE wins
    assert motion.heading_deg(frame(2.0)) == pytest.approx(300.0)  # ATTITUDE wins


def test_a_silent_source_gives_way_to_the_next(motion: MavlinkMotion) -> None:
    feed(motion, [mavlink2.MAVLink_attitude_message(1000 * t, 0, 0, 0.0, 0, 0, 0)
                  for t in range(2)])  # fmt: skip
    feed(motion, [global_position(1000 * t, 0, 0, 0, 120.0) for t in range(10)])
    assert motion.heading_deg(frame(0.5)) == pytest.approx(0.0)
    assert motion.heading_deg(frame(8.0)) == pytest.approx(120.0)  # ATTITUDE silent since 1 s


def test_vfr_hud_without_a_time_is_placed_after_the_last_stamped_message(
    motion: MavlinkMotion,
) -> None:
    hud = telemetry_reading(decoded(mavlink2.MAVLink_vfr_hud_message(0, 0, 10, 0, 50.0, 0)))
    assert hud is not None
    motion.record(hud, 100.0)  # nothing stamped yet: a boot-clock track cannot place it
    assert motion.heading_deg(frame(0.0)) is None
    gpi = telemetry_reading(decoded(global_position(4000, 0, 0, 0, 65535 / 100)))
    assert gpi is not None and gpi.heading_deg is None
    motion.record(gpi, 100.0)
    motion.record(hud, 100.5)
    motion.record(Reading("VFR_HUD", None, heading_deg=20.0), 101.5)
    assert motion.heading_deg(frame(5.0)) == pytest.approx(15.0)  # 10 at 4.5 s, 20 at 5.5 s


class TcpAutopilot:
    """A TCP server on loopback that plays an autopilot (as ArduPilot SITL on port 5760):
    it accepts a client, sends it ``LOCAL_POSITION_NED`` messages and hangs up."""

    def __init__(self) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.server.settimeout(15)
        self.port = int(self.server.getsockname()[1])

    def serve(self, boot_ms: range, north_per_s: float) -> None:
        """Accept one client, send it a position per boot time, then close."""
        client, _ = self.server.accept()
        with client:
            for ms in boot_ms:
                client.sendall(wire(mavlink2.MAVLink_local_position_ned_message(
                    ms, north_per_s * ms / 1000, 0.0, -50.0, 0, 0, 0)))  # fmt: skip
            time.sleep(0.3)


def test_a_lost_tcp_link_is_reported_and_reopened(caplog: pytest.LogCaptureFixture) -> None:
    autopilot = TcpAutopilot()
    served = threading.Thread(target=autopilot.serve, args=(range(0, 1001, 100), 2.0))
    served.start()
    caplog.set_level(logging.WARNING)
    motion = MavlinkMotion(f"tcp:127.0.0.1:{autopilot.port}", clock="boot", wait_s=0.0,
                           silence_s=60.0)  # fmt: skip
    try:
        served.join(15)
        deadline = time.monotonic() + 10
        while motion.link.losses == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert motion.link.losses == 1  # the autopilot hung up
        # it comes back (a restarted SITL): the link is reopened after the back-off
        autopilot.serve(range(5000, 7001, 100), 3.0)
        step = motion.odometry(frame(0.5), frame(1.0))
        later = motion.odometry(frame(5.5), frame(6.5))
    finally:
        motion.close()
        autopilot.server.close()
    assert motion.link.reopened >= 1
    assert step is not None and step.north_m == pytest.approx(1.0)
    assert later is not None and later.north_m == pytest.approx(3.0)
    lost = [r.getMessage() for r in caplog.records if "link lost" in r.getMessage()]
    assert lost and f"tcp:127.0.0.1:{autopilot.port}" in lost[0]


def test_a_silent_link_is_reported_and_reopened_with_back_off(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from pymavlink import mavutil

    port = free_port()
    caplog.set_level(logging.WARNING)
    motion = MavlinkMotion(f"udpin:127.0.0.1:{port}", clock="boot", wait_s=0.0, silence_s=0.2)
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    try:
        deadline = time.monotonic() + 10
        while motion.link.losses < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert motion.link.losses == 2 and motion.link.reopened >= 1  # waits 1 s, then 2 s
        while motion.last_time_s is None and time.monotonic() < deadline:
            sender.mav.global_position_int_send(1000, round(LAT0 * 1e7), round(LON0 * 1e7),
                                                0, 9000, 0, 0, 0, 1800)  # fmt: skip
            time.sleep(0.05)
        heading = motion.heading_deg(frame(1.0))
    finally:
        sender.close()
        motion.close()
    assert heading == pytest.approx(18.0)
    silent = [r.getMessage() for r in caplog.records if "no telemetry" in r.getMessage()]
    assert len(silent) >= 2 and "reopening in 1 s" in silent[0] and "in 2 s" in silent[1]


def test_an_autopilot_reboot_restarts_the_host_clock_mapping() -> None:
    motion = MavlinkMotion(f"udpin:127.0.0.1:{free_port()}", clock="host", wait_s=0.0,
                           silence_s=60.0)  # fmt: skip
    try:
        for boot_s, arrived, yaw in [(10.0, 1000.0, 10.0), (11.0, 1001.0, 20.0),
                                     (0.5, 1010.0, 100.0), (1.5, 1011.0, 110.0)]:  # fmt: skip
            motion.record(Reading("ATTITUDE", boot_s, heading_deg=yaw), arrived)
        assert motion.heading_deg(frame(1000.5)) == pytest.approx(15.0)
        # after the reboot the boot time starts again: its messages are still placed now
        assert motion.heading_deg(frame(1010.5)) == pytest.approx(105.0)
    finally:
        motion.close()


def test_a_three_hour_flight_keeps_a_few_seconds_of_telemetry(motion: MavlinkMotion) -> None:
    """3 h of LOCAL_POSITION_NED + ATTITUDE at 5 Hz, a frame a second, each step asked for
    as the telemetry arrives: the track never holds more than the seconds around the last
    frame, and every step is the one the whole recorded track gives."""
    from mafs_tools.online.motion import KEEP_S

    rate_hz, hours = 5, 3
    times = np.arange(hours * 3600 * rate_hz) / rate_hz
    north, east = 800 * np.sin(times / 900), 600 * np.sin(times / 400) + 0.5 * times
    yaw = 2.5 * np.sin(times / 700)  # rad, through north and south
    messages = []
    for t, n, e, y in zip(times, north, east, yaw, strict=True):
        ms = round(t * 1000)
        messages += [mavlink2.MAVLink_local_position_ned_message(ms, n, e, -120.0, 0, 0, 0),
                     mavlink2.MAVLink_attitude_message(ms, 0, 0, y, 0, 0, 0)]  # fmt: skip
    parsed = mavlink2.MAVLink(None).parse_buffer(b"".join(wire(m) for m in messages))
    assert parsed is not None and len(parsed) == len(messages)
    # what the autopilot sent, as the receiver decodes it (float32 on the wire)
    sent_n = np.array([m.x for m in parsed[::2]])
    sent_e = np.array([m.y for m in parsed[::2]])
    sent_yaw = np.unwrap(np.array([m.yaw for m in parsed[1::2]]))
    held, previous, fed = [], None, 0
    for second in range(1, hours * 3600 - 1):
        while fed < len(parsed) and parsed[fed].time_boot_ms <= (second + 0.5) * 1000:
            reading = telemetry_reading(parsed[fed])
            assert reading is not None
            motion.record(reading, 0.0)
            fed += 1
        now = frame(second + 0.1)
        step = motion.odometry(previous, now)
        held.append(motion.samples_held)
        if previous is not None:
            t0, t1 = previous.time_s, now.time_s
            assert step is not None and step.north_m is not None and step.east_m is not None
            assert step.north_m == pytest.approx(
                np.interp(t1, times, sent_n) - np.interp(t0, times, sent_n), abs=1e-6)  # fmt: skip
            assert step.east_m == pytest.approx(
                np.interp(t1, times, sent_e) - np.interp(t0, times, sent_e), abs=1e-6)  # fmt: skip
            turn = math.degrees(np.interp(t1, times, sent_yaw) - np.interp(t0, times, sent_yaw))
            assert step.dyaw_deg == pytest.approx(turn, abs=1e-6)
        previous = now
    # per quantity (east/north, height, heading) the samples of KEEP_S + the 0.4 s fed
    # past the frame, and the one before
    bound = 3 * ((KEEP_S + 0.4) * rate_hz + 2)
    assert len(parsed) // 2 > 50_000 and max(held) <= bound


def test_optical_flow_decodes_to_the_compensated_flow() -> None:
    message = mavlink2.MAVLink_optical_flow_rad_message(
        2_500_000, 3, 50_000, 0.125, -0.25, 0.0625, 0.5, 0.1, 0, 200, 0, 42.5)  # fmt: skip
    reading = telemetry_reading(decoded(message))
    assert reading is not None and reading.source == "OPTICAL_FLOW_RAD" and reading.boot_s == 2.5
    flow = reading.flow
    assert flow is not None and (flow.x_rad, flow.y_rad) == (0.0625, -0.75)
    assert (flow.interval_s, flow.distance_m, flow.quality, flow.sensor_id) == (0.05, 42.5, 200, 3)
    unknown = telemetry_reading(decoded(mavlink2.MAVLink_optical_flow_rad_message(
        1, 0, 1, 0, 0, 0, 0, 0, 0, 255, 0, -1.0)))  # fmt: skip
    assert unknown is not None and unknown.flow is not None and unknown.flow.distance_m is None
    # forward along +x: a positive flow about y; rightward along +y: a negative one about x
    from mafs_tools.online.mavlink import Flow, flow_body_step_m

    assert flow_body_step_m(Flow(0.0, 0.1, 0.05, None, 255), 50.0) == pytest.approx((5.0, 0.0))
    assert flow_body_step_m(Flow(-0.1, 0.0, 0.05, None, 255), 50.0) == pytest.approx((0.0, 5.0))


FLOW_HZ = 20


def flown(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A curved 60 s route: (north m, east m, yaw rad, height m) at times ``t`` (s); the
    aircraft yaws on its own (a multicopter), not along its track."""
    north = 150 * np.sin(t / 25)
    east = 7 * t - 40 * np.cos(t / 15)
    return north, east, 1.2 * np.sin(t / 9) + 0.3, 80 + 10 * np.sin(t / 20)


def flow_messages(duration_s: float, skipped: set[int], ranged: bool = True) -> list:
    """The route's true motion as OPTICAL_FLOW_RAD at FLOW_HZ (each interval's body-frame
    displacement integrated finely, over the height; the sensor's own rotation in both the
    flow and the gyro terms), each after the ATTITUDE and, at 5 Hz, the ALTITUDE of its
    end: messages ``skipped`` carry quality 0 and a flow that means nothing; every 7th
    has no distance (-1), none when not ``ranged``."""
    messages: list = []
    dt = 1 / FLOW_HZ
    rng = np.random.default_rng(8)
    for k in range(round(duration_s * FLOW_HZ) + 1):
        t = k * dt
        fine = np.linspace(t - dt, t, 41)
        north, east, yaw, height = flown(fine)
        messages.append(mavlink2.MAVLink_attitude_message(round(t * 1000), 0, 0, yaw[-1], 0, 0, 0))
        if k % (FLOW_HZ // 5) == 0:
            messages.append(mavlink2.MAVLink_altitude_message(
                round(t * 1e6), 0, 0, 0, height[-1], 0, 0))  # fmt: skip
        if k == 0:
            continue
        de, dn = np.diff(east), np.diff(north)
        middle = (yaw[1:] + yaw[:-1]) / 2
        forward = np.sum(de * np.sin(middle) + dn * np.cos(middle))
        right = np.sum(de * np.cos(middle) - dn * np.sin(middle))
        distance = float(height.mean())
        gyro_x, gyro_y = rng.normal(0, 0.02, 2)  # the sensor rolls and pitches
        flow_x, flow_y = -right / distance + gyro_x, forward / distance + gyro_y
        quality = 0 if k in skipped else 180
        if k in skipped:
            flow_x, flow_y = 3.0, -2.0
        no_range = not ranged or k % 7 == 3
        messages.append(mavlink2.MAVLink_optical_flow_rad_message(
            round(t * 1e6), 0, round(dt * 1e6), flow_x, flow_y, gyro_x, gyro_y, 0.0, 0,
            quality, 0, -1.0 if no_range else distance))  # fmt: skip
    return messages


def test_optical_flow_over_loopback_gives_the_route_steps() -> None:
    """Over TCP on loopback (lossless, as ArduPilot SITL's port 5760: a UDP burst of
    1,200 messages can lose datagrams on a loaded machine, which is not what is tested)."""
    skipped = set(range(300, 306)) | {500, 777}
    messages = flow_messages(60.0, skipped)
    flows = sum(m.get_type() == "OPTICAL_FLOW_RAD" for m in messages)
    autopilot, finished = TcpAutopilot(), threading.Event()

    def serve() -> None:
        client, _ = autopilot.server.accept()
        with client:
            client.sendall(b"".join(wire(message) for message in messages))
            finished.wait(30)

    served = threading.Thread(target=serve)
    served.start()
    motion = MavlinkMotion(f"tcp:127.0.0.1:{autopilot.port}", clock="boot", wait_s=60.0,
                           silence_s=60.0)  # fmt: skip
    try:
        frames = [frame(t) for t in np.arange(1.0, 59.5, 2.3)]
        steps = [motion.odometry(a, b) for a, b in itertools.pairwise(frames)]
        deadline = time.monotonic() + 10  # the messages after the last frame
        while motion.flow.used + motion.flow.quality_0 < flows and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        finished.set()
        served.join(15)
        motion.close()
        autopilot.server.close()
    assert motion.flow.quality_0 == len(skipped) and motion.flow.unusable == 0
    assert motion.flow.used == flows - len(skipped)
    for a, b, step in zip(frames, frames[1:], steps, strict=False):
        north, east, _, _ = flown(np.array([a.time_s, b.time_s]))
        lost_n = lost_e = 0.0  # what the skipped intervals saw is lost, nothing else
        for k in skipped:
            if a.time_s <= k / FLOW_HZ <= b.time_s:
                n, e, _, _ = flown(np.array([(k - 1) / FLOW_HZ, k / FLOW_HZ]))
                lost_n, lost_e = lost_n + n[1] - n[0], lost_e + e[1] - e[0]
        assert step is not None and step.north_m is not None and step.east_m is not None
        assert step.north_m == pytest.approx(north[1] - north[0] - lost_n, abs=0.01)
        assert step.east_m == pytest.approx(east[1] - east[0] - lost_e, abs=0.01)


def test_flow_is_the_last_horizontal_source_unless_chosen() -> None:
    """LOCAL_POSITION_NED (here: hovering) wins over the flow in auto; chosen, the flow
    alone gives the step."""
    messages = flow_messages(4.0, set(), ranged=False)  # the height scales every flow
    messages += [mavlink2.MAVLink_local_position_ned_message(100 * i, 0.0, 0.0, -80.0, 0, 0, 0)
                 for i in range(41)]  # fmt: skip
    north, east, _, _ = flown(np.array([1.0, 3.5]))
    for horizontal, expected in [("auto", (0.0, 0.0)), ("OPTICAL_FLOW_RAD", (north, east))]:
        motion = MavlinkMotion(f"udpin:127.0.0.1:{free_port()}", clock="boot", wait_s=0.0,
                               silence_s=60.0, horizontal=horizontal)  # fmt: skip
        try:
            feed(motion, messages)
            step = motion.odometry(frame(1.0), frame(3.5))
        finally:
            motion.close()
        assert step is not None and motion.flow.used == 80
        want_n, want_e = (np.diff(v)[0] if isinstance(v, np.ndarray) else v for v in expected)
        assert (step.north_m, step.east_m) == pytest.approx((want_n, want_e), abs=0.05)


def test_an_unknown_horizontal_source_is_refused() -> None:
    from mafs_tools.errors import InputError

    with pytest.raises(InputError, match=r"^--mavlink-horizontal GPS_RAW_INT: expected auto"):
        MavlinkMotion(f"udpin:127.0.0.1:{free_port()}", horizontal="GPS_RAW_INT")


def test_an_autopilot_heartbeat_missing_for_3_s_is_reported(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Over UDP loopback: the autopilot's HEARTBEAT at 5 Hz, then none for 4 s while its
    telemetry goes on (a GCS's and mafs's own heartbeats do not count), then back."""
    from pymavlink import mavutil

    port = free_port()
    caplog.set_level(logging.INFO)
    motion = MavlinkMotion(f"udpin:127.0.0.1:{port}", clock="host", wait_s=0.0, silence_s=60.0)
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    start = time.monotonic()
    try:
        while (elapsed := time.monotonic() - start) < 6.0:
            sender.mav.attitude_send(round(elapsed * 1000), 0, 0, 0.5, 0, 0, 0)
            if elapsed < 1.0 or elapsed > 5.0:  # ArduPilot: a quadrotor
                sender.mav.heartbeat_send(2, 3, 81, 0, 4)
            else:  # a GCS, and a companion like mafs: no autopilot
                gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
                gcs.mav.heartbeat_send(18, 8, 0, 0, 4)
            time.sleep(0.2)
        time.sleep(0.3)
    finally:
        sender.close()
        gcs.close()
        motion.close()
    assert motion.heartbeat.heard and motion.heartbeat.gaps == 1
    assert 3.0 < motion.heartbeat.longest_gap_s < 5.0  # ~4 s: 1 s to 5 s
    assert motion.link.losses == 0  # the telemetry went on: the link was not lost
    said = [r.getMessage() for r in caplog.records if "HEARTBEAT" in r.getMessage()]
    assert len(said) == 2 and f"--mavlink udpin:127.0.0.1:{port}" in said[0]
    assert "has not been heard for 3." in said[0] and "back after 4." in said[1]


def test_an_autopilot_never_heard_is_reported_once() -> None:
    motion = MavlinkMotion(f"udpin:127.0.0.1:{free_port()}", wait_s=0.0, silence_s=60.0,
                           heartbeat_timeout_s=0.2)  # fmt: skip
    try:
        time.sleep(0.8)
    finally:
        motion.close()
    assert not motion.heartbeat.heard and motion.heartbeat.gaps == 1
    assert motion.heartbeat.longest_gap_s > 0.5
