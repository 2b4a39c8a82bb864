"""Fix -> wire formats: MAVLink GPS_INPUT and VISION_POSITION_ESTIMATE, NMEA GGA/RMC, decoded by independent parsers
(pymavlink, pynmea2) over real loopback sockets."""

from __future__ import annotations

import itertools
import logging
import math
import select
import socket
import threading
import time
from dataclasses import replace

import numpy as np
import pynmea2
import pytest
from pymavlink import mavutil

from localization.estimate import ModeCovariance
from localization.online import Fix
from mafs_tools.online.sinks import (
    IGNORE_ALT,
    LocalOrigin,
    MavlinkSink,
    NmeaSink,
    gps_input,
    gps_week_time,
    nmea_checksum,
    nmea_sentences,
    pose_covariance,
)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


SPREAD = ModeCovariance(north_m2=4.0, east_m2=1.0, north_east_m2=1.2, alt_m2=2.25, yaw_deg2=9.0)
"""A mode's particles: twice as spread north as east, correlated."""


def a_fix(valid: bool = True, lat: float = 60.16952319, lon: float = -24.94624939) -> Fix:
    return Fix(
        sequence=3, frame="000003.jpg", time_s=15.0, lat=lat, lon=lon, alt_m=151.25,
        yaw_deg=324.43, accuracy_m=7.5, valid=valid, converged=valid, modes=1,
        particles=1000, latency_s=0.05, covariance=SPREAD if valid else None,
    )  # fmt: skip


def horizontal_block(accuracy_m: float, spread: ModeCovariance) -> list[float]:
    """(north, north-east, east) as pose_covariance scales them: the trace of a round
    Gaussian whose 90 % radius is the accuracy."""
    round_m2 = (accuracy_m / math.sqrt(-2 * math.log(0.1))) ** 2
    scale = 2 * round_m2 / (spread.north_m2 + spread.east_m2)
    return [scale * spread.north_m2, scale * spread.north_east_m2, scale * spread.east_m2]


def test_gps_week_time_matches_the_gps_calendar() -> None:
    # 2023-11-14T22:13:20Z: GPS seconds 1,384,035,218 (18 leap seconds) = week 2288 + 252,818 s
    assert gps_week_time(1_700_000_000.0) == (2288, 252_818_000)
    assert gps_week_time(315_964_800.0 - 18) == (0, 0)


def test_gps_input_fields() -> None:
    valid = gps_input(a_fix(), 1_700_000_000.25, ground_amsl_m=12.0)
    assert valid.fix_type == 3 and valid.satellites_visible == 0
    assert abs(valid.lat / 1e7 - 60.16952319) <= 0.5e-7
    assert abs(valid.lon / 1e7 + 24.94624939) <= 0.5e-7
    assert valid.alt == pytest.approx(163.25) and not valid.ignore_flags & IGNORE_ALT
    assert valid.yaw == 32443 and valid.horiz_accuracy == 7.5
    assert valid.time_usec == 1_700_000_000_250_000
    lost = gps_input(a_fix(valid=False), 1_700_000_000.0, ground_amsl_m=None)
    assert lost.fix_type == 0 and lost.yaw == 0 and lost.ignore_flags & IGNORE_ALT
    north = gps_input(Fix(**{**a_fix().__dict__, "yaw_deg": 0.001}), 0.0, None)
    assert north.yaw == 36000  # 0 means "no yaw" in MAVLink: north is 36000


def test_gps_input_reaches_a_mavlink_listener_on_loopback() -> None:
    port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    sink = MavlinkSink(f"udpout:127.0.0.1:{port}", system_id=7, component_id=191)
    fixes = [a_fix(valid=False), a_fix(lat=45.1234567, lon=7.7654321)]
    for fix in fixes:
        sink.send(fix)
    got = [listener.recv_match(type="GPS_INPUT", blocking=True, timeout=5) for _ in fixes]
    sink.close()
    listener.close()
    assert all(m is not None for m in got)
    assert [m.fix_type for m in got] == [0, 3]
    assert got[1].get_srcSystem() == 7 and got[1].get_srcComponent() == 191
    assert got[1].yaw == 32443  # a MAVLink 2 extension field: it arrives
    for fix, message in zip(fixes, got, strict=True):
        assert abs(message.lat * 1e-7 - fix.lat) <= 1e-7
        assert abs(message.lon * 1e-7 - fix.lon) <= 1e-7


def test_the_sink_sends_its_own_heartbeat_every_second() -> None:
    """The companion's HEARTBEAT (an onboard controller, no autopilot) on the output link at
    1 Hz from the start, whether fixes are sent or not, with the sink's ids."""
    port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    sink = MavlinkSink(f"udpout:127.0.0.1:{port}", system_id=7, component_id=191)
    beats, arrived, end = [], [], time.monotonic() + 3.4
    try:
        while time.monotonic() < end:
            message = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            if message is not None:
                beats.append(message)
                arrived.append(time.monotonic())
    finally:
        sink.close()
        listener.close()
    assert 3 <= len(beats) <= 5 and len(beats) <= sink.heartbeats <= len(beats) + 1  # 0, 1, 2, 3 s
    assert all(0.5 < b - a < 1.6 for a, b in itertools.pairwise(arrived))
    for beat in beats:
        assert (beat.type, beat.autopilot, beat.system_status) == (18, 8, 4)
        assert (beat.base_mode, beat.custom_mode) == (0, 0)
        assert (beat.get_srcSystem(), beat.get_srcComponent()) == (7, 191)


def test_nmea_sentences_parse_with_valid_checksums() -> None:
    gga, rmc = nmea_sentences(a_fix(), 1_700_000_000.5, ground_amsl_m=10.0)
    assert gga.endswith("\r\n") and rmc.endswith("\r\n")
    parsed_gga = pynmea2.parse(gga.strip(), check=True)
    parsed_rmc = pynmea2.parse(rmc.strip(), check=True)
    assert parsed_gga.gps_qual == 6 and parsed_rmc.status == "A"
    assert abs(parsed_gga.latitude - 60.16952319) < 1e-7
    assert abs(parsed_gga.longitude + 24.94624939) < 1e-7
    assert float(parsed_gga.altitude) == pytest.approx(161.2, abs=0.06)
    assert parsed_rmc.datestamp.isoformat() == "2023-11-14"
    assert parsed_gga.timestamp.isoformat().startswith("22:13:20")
    bad_gga, bad_rmc = nmea_sentences(a_fix(valid=False), 1_700_000_000.0, None)
    assert pynmea2.parse(bad_gga.strip(), check=True).gps_qual == 0
    assert pynmea2.parse(bad_rmc.strip(), check=True).status == "V"
    body = gga[1 : gga.index("*")]
    assert gga.strip().endswith("*" + nmea_checksum(body))


def test_nmea_of_a_longitude_that_rounds_to_a_whole_degree() -> None:
    gga, _ = nmea_sentences(a_fix(lat=10.99999999999, lon=-0.0000000001), 0.0, None)
    parsed = pynmea2.parse(gga.strip(), check=True)
    assert parsed.lat == "1100.000000" and abs(parsed.latitude - 11.0) < 1e-9


def test_nmea_reaches_a_udp_listener() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as server:
        server.bind(("127.0.0.1", 0))
        server.settimeout(5)
        port = server.getsockname()[1]
        sink = NmeaSink(f"udp:127.0.0.1:{port}")
        sink.send(a_fix())
        lines = [server.recv(512).decode("ascii") for _ in range(2)]
        sink.close()
    kinds = [pynmea2.parse(line.strip(), check=True).sentence_type for line in lines]
    assert kinds == ["GGA", "RMC"]


@pytest.mark.parametrize("url", ["udp:nohost", "tcp:1.2.3.4:5", "udp:127.0.0.1:99999"])
def test_a_bad_nmea_url_is_refused(url: str) -> None:
    from mafs_tools.errors import InputError

    with pytest.raises(InputError, match=r"^--nmea-out "):
        NmeaSink(url)


def collect_gps_input(port: int, stop: threading.Event) -> tuple[list[object], threading.Thread]:
    """A listener thread gathering every GPS_INPUT sent to 127.0.0.1:port until ``stop``."""
    link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    got: list[object] = []

    def listen() -> None:
        while not stop.is_set():
            message = link.recv_match(type="GPS_INPUT", blocking=True, timeout=0.1)
            if message is not None:
                got.append(message)
        time.sleep(0.2)
        while (message := link.recv_match(type="GPS_INPUT", blocking=False)) is not None:
            got.append(message)
        link.close()

    thread = threading.Thread(target=listen, daemon=True)
    thread.start()
    return got, thread


def vision_fixes() -> list[Fix]:
    """No fix, two fixes, no fix, a fix again (a re-acquisition: the estimate may jump)."""
    base = a_fix()
    return [
        replace(base, valid=False, accuracy_m=9999.0, covariance=None),
        replace(base, lat=60.1700000, lon=24.9400000, alt_m=120.0, yaw_deg=0.0),
        replace(base, lat=60.1709000, lon=24.9420000, alt_m=118.5, yaw_deg=270.0, accuracy_m=12.0),
        replace(base, valid=False, accuracy_m=9999.0, covariance=None),
        replace(base, lat=60.1690000, lon=24.9380000, alt_m=121.0, yaw_deg=90.0),
    ]


def geodesic_north_east_m(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    from pyproj import Geod

    azimuth, _, distance = Geod(ellps="WGS84").inv(lon0, lat0, lon, lat)
    return distance * math.cos(math.radians(azimuth)), distance * math.sin(math.radians(azimuth))


@pytest.mark.parametrize("given_origin", [True, False], ids=["given origin", "first fix"])
def test_vision_position_estimate_reaches_a_mavlink_listener(given_origin: bool) -> None:
    port = free_udp_port()
    origin = LocalOrigin(lat=60.1695, lon=24.9410, alt_m=20.0) if given_origin else None
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    sink = MavlinkSink(f"udpout:127.0.0.1:{port}", system_id=1, component_id=197,
                       message="vision_position_estimate", origin=origin)  # fmt: skip
    fixes = vision_fixes()
    sent_at = time.time()
    for fix in fixes:
        sink.send(fix)
    got = [listener.recv_match(type="VISION_POSITION_ESTIMATE", blocking=True, timeout=5)
           for _ in range(3)]  # fmt: skip
    extra = listener.recv_match(type="VISION_POSITION_ESTIMATE", blocking=True, timeout=0.3)
    sink.close()
    listener.close()
    assert all(m is not None for m in got) and extra is None  # valid fixes only
    valid = [f for f in fixes if f.valid]
    reference = origin or LocalOrigin(valid[0].lat, valid[0].lon, valid[0].alt_m)
    assert [m.reset_counter for m in got] == [0, 0, 1]
    for fix, message in zip(valid, got, strict=True):
        north, east = geodesic_north_east_m(reference.lat, reference.lon, fix.lat, fix.lon)
        assert message.x == pytest.approx(north, rel=0.005, abs=0.01)
        assert message.y == pytest.approx(east, rel=0.005, abs=0.01)
        assert message.z == pytest.approx(-(fix.alt_m - reference.alt_m), abs=1e-4)
        yaw = math.degrees(message.yaw) % 360.0
        assert min(abs(yaw - fix.yaw_deg), 360 - abs(yaw - fix.yaw_deg)) < 1e-4
        assert message.roll == message.pitch == 0.0
        cov = list(message.covariance)
        block = horizontal_block(fix.accuracy_m, SPREAD)
        assert [cov[0], cov[1], cov[6]] == pytest.approx(block, rel=1e-6)
        assert cov[11] == pytest.approx(2.25, rel=1e-6)  # the altitude's variance
        assert [cov[15], cov[18]] == pytest.approx([math.pi**2] * 2)  # roll, pitch: unmeasured
        assert cov[20] == pytest.approx(math.radians(3.0) ** 2, rel=1e-6)  # yaw: 3 deg sigma
        assert all(cov[i] == 0.0 for i in range(21) if i not in (0, 1, 6, 11, 15, 18, 20))
        assert abs(message.usec / 1e6 - (sent_at - fix.latency_s)) < 1.0
        assert message.get_srcComponent() == 197
    if not given_origin:
        assert (got[0].x, got[0].y, got[0].z) == (0.0, 0.0, 0.0)


def test_a_fix_at_90_percent_radius_of_its_covariance() -> None:
    # the covariance's per-axis sigma puts 90 % of a round Gaussian's mass inside the accuracy
    rng = np.random.default_rng(5)
    round_cloud = ModeCovariance(north_m2=1.0, east_m2=1.0, north_east_m2=0.0, alt_m2=0.0,
                                 yaw_deg2=0.0)  # fmt: skip
    covariance = pose_covariance(10.0, round_cloud)
    assert covariance[0] == covariance[6] and covariance[1] == 0.0
    sigma = math.sqrt(covariance[0])
    radii = np.hypot(*rng.normal(0.0, sigma, (2, 200_000)))
    assert float(np.mean(radii <= 10.0)) == pytest.approx(0.9, abs=0.005)


def test_a_covariance_unknown_is_nan_first() -> None:
    unknown = pose_covariance(9999.0, None)
    assert len(unknown) == 21 and math.isnan(unknown[0]) and not any(unknown[1:])


def a_cloud(count: int, seed: int) -> tuple[object, float]:
    """A converged cloud on a 0.5 m grid: (Particles, metres per pixel): horizontally
    an elongated, tilted Gaussian (3 m and 1.2 m sigmas, its long axis 30 deg east of
    north), altitudes about 120 m, yaws about north (across 0/360)."""
    import torch

    from localization.state import Particles

    rng = np.random.default_rng(seed)
    along, across = rng.normal(0, 3.0, count), rng.normal(0, 1.2, count)
    axis = math.radians(30.0)
    north = along * math.cos(axis) - across * math.sin(axis)
    east = along * math.sin(axis) + across * math.cos(axis)
    mpp = 0.5
    col, row = 400 + east / mpp, 300 - north / mpp
    yaw = (rng.normal(0, 4.0, count) + 360.0) % 360.0
    alt = rng.normal(120.0, 1.5, count)
    tensors = [torch.tensor(v, dtype=torch.float32) for v in (col, row, alt, yaw)]
    return Particles(*tensors, torch.zeros(count)), mpp


def test_vision_position_estimate_carries_the_mode_particles_covariance() -> None:
    """Particles -> the filter's estimate -> a fix -> VISION_POSITION_ESTIMATE on loopback:
    the decoded covariance is the one computed here from the particles themselves."""
    import torch

    from localization.estimate import estimate
    from localization.filter import StepResult
    from localization.online import CapturedFrame, horizontal_accuracy_m, make_fix
    from localization.trajectory import FrameEstimate

    particles, mpp = a_cloud(1500, seed=2)
    est = estimate(particles, mpp, torch.Generator().manual_seed(0))
    mode = est.mode
    assert est.converged and mode.mass == 1.0  # every particle in the one mode
    result = StepResult(est, particle_count=1500, ess=1500.0, beta=1.0, mean_cost=0.0,
                        reseeded=0)  # fmt: skip
    frame_estimate = FrameEstimate(
        frame="f", time_s=0.0, lat=60.17, lon=24.94, alt_m=mode.alt, yaw_deg=mode.yaw,
        converged=True, spread_m=mode.spread_m, particle_count=1500, processing_s=0.0,
    )  # fmt: skip
    image = np.zeros((2, 2, 3), np.uint8)
    fix = make_fix(CapturedFrame(0, "f", 0.0, time.monotonic(), image), result, frame_estimate)
    assert fix.valid and fix.accuracy_m == horizontal_accuracy_m(mode.spread_m)
    port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    sink = MavlinkSink(f"udpout:127.0.0.1:{port}", message="vision_position_estimate")
    sink.send(fix)
    message = listener.recv_match(type="VISION_POSITION_ESTIMATE", blocking=True, timeout=5)
    sink.close()
    listener.close()
    assert message is not None
    # from the particles: north is up the map (-row), east along the columns
    north = -particles.row.double().numpy() * mpp
    east = particles.col.double().numpy() * mpp
    cloud = np.cov(np.stack([north, east]), bias=True)
    turn = (particles.yaw.double().numpy() - mode.yaw + 180.0) % 360.0 - 180.0
    spread = ModeCovariance(north_m2=cloud[0, 0], east_m2=cloud[1, 1],
                            north_east_m2=cloud[0, 1], alt_m2=float(np.var(particles.alt.double().numpy())),
                            yaw_deg2=float(np.mean(turn**2)))  # fmt: skip
    cov = list(message.covariance)
    assert [cov[0], cov[1], cov[6]] == pytest.approx(horizontal_block(fix.accuracy_m, spread),
                                                     rel=1e-5)  # fmt: skip
    assert cov[1] > 0.3 * math.sqrt(cov[0] * cov[6])  # tilted east of north: correlated
    assert cov[0] > cov[6]  # longer north-south than east-west at 30 deg
    assert cov[11] == pytest.approx(spread.alt_m2, rel=1e-5)
    assert cov[20] == pytest.approx(math.radians(1.0) ** 2 * spread.yaw_deg2, rel=1e-5)
    assert math.degrees(math.sqrt(cov[20])) == pytest.approx(4.0, rel=0.1)  # across north


class TcpAutopilot:
    """A TCP server on loopback that plays an autopilot: each :meth:`session` accepts one
    client, decodes what it sends for ``seconds`` and hangs up."""

    def __init__(self) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.server.settimeout(15)
        self.port = int(self.server.getsockname()[1])

    def session(self, seconds: float) -> list[object]:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        client, _ = self.server.accept()
        parser, got = mavlink2.MAVLink(None), []
        client.settimeout(0.05)
        end = time.monotonic() + seconds
        with client:
            while time.monotonic() < end:
                try:
                    data = client.recv(4096)
                except TimeoutError:
                    continue
                got += parser.parse_buffer(data) or []
        return got


def test_a_lost_mavlink_out_link_is_reported_and_reopened(
    caplog: pytest.LogCaptureFixture,
) -> None:
    autopilot = TcpAutopilot()
    first: list[object] = []
    served = threading.Thread(target=lambda: first.extend(autopilot.session(0.5)))
    served.start()
    caplog.set_level(logging.WARNING)
    sink = MavlinkSink(f"tcp:127.0.0.1:{autopilot.port}")
    stop = threading.Event()

    def keep_sending() -> None:
        latitude = 45.0
        while not stop.is_set():
            latitude += 1e-6
            sink.send(a_fix(lat=latitude))
            time.sleep(0.02)

    sender = threading.Thread(target=keep_sending)
    sender.start()
    try:
        served.join(15)  # the autopilot hung up after 0.5 s; it is back at once
        second = autopilot.session(1.5)
    finally:
        stop.set()
        sender.join(5)
        sink.close()
        autopilot.server.close()
    kinds = {m.get_type() for m in first + second}
    assert kinds == {"GPS_INPUT", "HEARTBEAT"}  # the fixes, and the sink's own heartbeat
    first, second = ([m for m in got if m.get_type() == "GPS_INPUT"] for got in (first, second))
    assert first and second
    assert sink.link.losses >= 1 and sink.link.reopened >= 1 and sink.unsent > 0
    lats = [m.lat for m in first + second]
    assert lats == sorted(lats) and abs(second[0].lat * 1e-7 - 45.0) < 0.01
    assert any("--mavlink-out" in r.getMessage() and "link lost" in r.getMessage()
               for r in caplog.records)  # fmt: skip


def test_a_serial_link_that_dies_is_reported_not_printed(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    import os

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    controller, device = os.openpty()  # a pseudo-terminal: the serial port of the test
    caplog.set_level(logging.WARNING)
    sink = MavlinkSink(os.ttyname(device))
    try:
        sink.send(a_fix())
        parser, types = mavlink2.MAVLink(None), []
        deadline = time.monotonic() + 5  # the 1 Hz HEARTBEAT may come first, alone
        while "GPS_INPUT" not in types and time.monotonic() < deadline:
            if select.select([controller], [], [], 0.2)[0]:
                types += [
                    m.get_type() for m in parser.parse_buffer(os.read(controller, 1024)) or []
                ]
        os.close(controller)  # the cable is pulled
        for _ in range(3):
            sink.send(a_fix())
    finally:
        sink.close()
        os.close(device)
    assert "GPS_INPUT" in types
    assert sink.link.losses == 1 and sink.unsent == 3
    assert any("link lost" in r.getMessage() for r in caplog.records)
    assert capsys.readouterr().out == ""  # pymavlink's own "Device ... is dead" print: none
