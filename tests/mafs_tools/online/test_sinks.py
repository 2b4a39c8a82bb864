"""Fix -> wire formats: MAVLink GPS_INPUT and NMEA GGA/RMC, decoded by independent parsers
(pymavlink, pynmea2) over real loopback sockets."""

from __future__ import annotations

import socket
import threading
import time

import pynmea2
import pytest
from pymavlink import mavutil

from localization.online import Fix
from mafs_tools.online.sinks import (
    IGNORE_ALT,
    MavlinkSink,
    NmeaSink,
    gps_input,
    gps_week_time,
    nmea_checksum,
    nmea_sentences,
)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def a_fix(valid: bool = True, lat: float = 60.16952319, lon: float = -24.94624939) -> Fix:
    return Fix(
        sequence=3, frame="000003.jpg", time_s=15.0, lat=lat, lon=lon, alt_m=151.25,
        yaw_deg=324.43, accuracy_m=7.5, valid=valid, converged=valid, modes=1,
        particles=1000, latency_s=0.05,
    )  # fmt: skip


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
    for fix, message in zip(fixes, got, strict=True):
        assert abs(message.lat * 1e-7 - fix.lat) <= 1e-7
        assert abs(message.lon * 1e-7 - fix.lon) <= 1e-7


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
