"""``mafs run`` end to end on loopback: a replayed simulated route, fixes decoded by a
pymavlink listener and pynmea2, the offline trajectory reproduced, drops counted."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pynmea2
import pytest
from numpy.typing import NDArray
from pymavlink import mavutil

from mafs_tools.cli.main import main

FILTER = ["--particles", "600", "--seed", "3"]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def mavlink_listener(
    port: int, stop: threading.Event, message_type: str = "GPS_INPUT"
) -> tuple[list, threading.Thread]:
    """A thread gathering every ``message_type`` message sent to 127.0.0.1:port until
    ``stop`` (and a moment after, for the last datagrams)."""
    link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    got: list = []

    def listen() -> None:
        deadline = math.inf
        while time.monotonic() < deadline:
            if stop.is_set() and deadline == math.inf:
                deadline = time.monotonic() + 0.5
            message = link.recv_match(type=message_type, blocking=True, timeout=0.05)
            if message is not None:
                got.append(message)
        link.close()

    thread = threading.Thread(target=listen, daemon=True)
    thread.start()
    return got, thread


def udp_lines(stop: threading.Event) -> tuple[int, list[str], threading.Thread]:
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(0.05)
    lines: list[str] = []

    def listen() -> None:
        quiet = 0
        while not stop.is_set() or quiet < 10:
            try:
                lines.append(server.recv(512).decode("ascii"))
                quiet = 0
            except TimeoutError:
                quiet += stop.is_set()
        server.close()

    thread = threading.Thread(target=listen, daemon=True)
    thread.start()
    return int(server.getsockname()[1]), lines, thread


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def replay(clean_route: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One unpaced replay of the clean route with every sink, and the offline run."""
    work = tmp_path_factory.mktemp("online")
    stop = threading.Event()
    mav_port = free_udp_port()
    messages, mav_thread = mavlink_listener(mav_port, stop)
    nmea_port, nmea, nmea_thread = udp_lines(stop)
    args = ["run", "--source", str(clean_route), "--masks", "--speed", "max", *FILTER,
            "--mavlink-out", f"udpout:127.0.0.1:{mav_port}", "--nmea-out",
            f"udp:127.0.0.1:{nmea_port}", "--jsonl", str(work / "fixes.jsonl"),
            "--out", str(work / "online"), "--quiet"]  # fmt: skip
    assert main(args) == 0
    stop.set()
    mav_thread.join(5)
    nmea_thread.join(5)
    offline = ["localize", str(clean_route), "--masks", *FILTER, "--out", str(work / "offline")]
    assert main([*offline, "--quiet", "--no-plots"]) == 0
    fixes = [json.loads(line) for line in (work / "fixes.jsonl").read_text().splitlines()]
    return {"work": work, "messages": messages, "nmea": nmea, "fixes": fixes}


def test_a_replay_with_nothing_dropped_is_the_offline_trajectory(replay: dict) -> None:
    work = replay["work"]
    online = (work / "online" / "trajectory.csv").read_bytes()
    assert online == (work / "offline" / "trajectory.csv").read_bytes()
    summary = json.loads((work / "online" / "online.json").read_text())
    assert summary["frames_dropped"] == 0 and summary["frames_bad"] == 0
    assert summary["frames_processed"] == len(rows(work / "offline" / "trajectory.csv")) == 21
    metrics = json.loads((work / "online" / "metrics.json").read_text())
    offline = json.loads((work / "offline" / "metrics.json").read_text())
    assert metrics["recall_at_10"] == offline["recall_at_10"] > 0.5


def test_gps_input_carries_the_estimates_and_the_fix_state(replay: dict) -> None:
    messages, fixes = replay["messages"], replay["fixes"]
    trajectory = rows(replay["work"] / "online" / "trajectory.csv")
    assert len(messages) == len(fixes) == len(trajectory)
    valid = [f["valid"] for f in fixes]
    first = valid.index(True)
    assert first > 0 and all(valid[first : first + 3])  # no fix, then a fix
    for message, fix, row in zip(messages, fixes, trajectory, strict=True):
        assert message.fix_type == (3 if fix["valid"] else 0)
        assert abs(message.lat * 1e-7 - float(row["lat"])) <= 1e-7
        assert abs(message.lon * 1e-7 - float(row["lon"])) <= 1e-7
        if fix["valid"]:
            assert message.horiz_accuracy == pytest.approx(fix["accuracy_m"], abs=0.01)
            assert row["converged"] == "1"


def test_nmea_sentences_follow_the_fixes(replay: dict) -> None:
    parsed = [pynmea2.parse(line.strip(), check=True) for line in replay["nmea"]]
    gga = [p for p in parsed if p.sentence_type == "GGA"]
    rmc = [p for p in parsed if p.sentence_type == "RMC"]
    assert len(gga) == len(rmc) == len(replay["fixes"])
    for sentence, fix in zip(gga, replay["fixes"], strict=True):
        assert sentence.gps_qual == (6 if fix["valid"] else 0)
        assert abs(sentence.latitude - fix["lat"]) < 1e-7
    assert [r.status for r in rmc] == ["A" if f["valid"] else "V" for f in replay["fixes"]]


def test_frames_the_loop_has_no_time_for_are_dropped_and_counted(
    clean_route: Path, tmp_path: Path
) -> None:
    # 21 frames 1 s apart played 50x faster: one every 20 ms, a filter step takes longer
    out = tmp_path / "fast"
    assert main(["run", "--source", str(clean_route), "--masks", "--speed", "50", *FILTER,
                 "--out", str(out), "--jsonl", str(tmp_path / "f.jsonl"), "--quiet"]) == 0  # fmt: skip
    summary = json.loads((out / "online.json").read_text())
    fixes = [json.loads(line) for line in (tmp_path / "f.jsonl").read_text().splitlines()]
    sequences = [f["sequence"] for f in fixes]
    assert summary["frames_dropped"] > 0
    assert summary["frames_processed"] + summary["frames_dropped"] == 21
    assert summary["frames_processed"] == len(fixes) == len(set(sequences))
    assert sequences == sorted(sequences) and sequences[0] == 0
    scored = rows(out / "scored.csv")
    assert [r["frame"] for r in scored] == [f["frame"] for f in fixes]
    latencies = np.array([f["latency_ms"] for f in fixes])
    assert (latencies > 0).all()
    assert summary["latency_ms_p50"] == pytest.approx(np.median(latencies), abs=0.2)


def test_vision_position_estimate_follows_the_valid_fixes(
    clean_route: Path, tmp_path: Path
) -> None:
    from mafs_tools.geo import local_offsets_m

    port, stop = free_udp_port(), threading.Event()
    got, listener = mavlink_listener(port, stop, "VISION_POSITION_ESTIMATE")
    jsonl, out = tmp_path / "fixes.jsonl", tmp_path / "online"
    args = ["run", "--source", str(clean_route), "--masks", "--speed", "max", *FILTER,
            "--mavlink-out", f"udpout:127.0.0.1:{port}", "--mavlink-out-msg",
            "vision_position_estimate", "--jsonl", str(jsonl), "--out", str(out), "--quiet"]  # fmt: skip
    assert main(args) == 0
    stop.set()
    listener.join(5)
    fixes = [json.loads(line) for line in jsonl.read_text().splitlines()]
    valid = [f for f in fixes if f["valid"]]
    assert valid and len(got) == len(valid) < len(fixes)  # nothing sent without a fix
    trajectory = {r["frame"]: r for r in rows(out / "trajectory.csv")}
    first = trajectory[valid[0]["frame"]]
    lat0, lon0, alt0 = float(first["lat"]), float(first["lon"]), float(first["alt_m"])
    spells = np.cumsum(np.diff([f["valid"] for f in fixes], prepend=False) == 1) - 1
    resets = [int(spell) for spell, f in zip(spells, fixes, strict=True) if f["valid"]]
    for message, fix, reset in zip(got, valid, resets, strict=True):
        row = trajectory[fix["frame"]]
        east, north = local_offsets_m(lon=float(row["lon"]), lat=float(row["lat"]),
                                      lon0=lon0, lat0=lat0)  # fmt: skip
        assert message.x == pytest.approx(float(north), abs=2e-3)
        assert message.y == pytest.approx(float(east), abs=2e-3)
        assert message.z == pytest.approx(-(float(row["alt_m"]) - alt0), abs=0.02)
        # the particles' horizontal covariance, as big as the accuracy says (its trace
        # a round Gaussian's whose 90 % radius that is), z and yaw of the particles
        sigma = fix["accuracy_m"] / math.sqrt(-2 * math.log(0.1))
        cov = list(message.covariance)
        assert cov[0] + cov[6] == pytest.approx(2 * sigma**2, rel=0.01)
        assert cov[0] > 0 and cov[6] > 0 and cov[1] ** 2 < cov[0] * cov[6]
        assert 0 < cov[11] < 100 and 0 < cov[20] < math.radians(30) ** 2
        assert message.reset_counter == reset
    summary = json.loads((out / "online.json").read_text())
    assert summary["mavlink_out_lost"] == summary["mavlink_out_unsent"] == 0
    assert summary["mavlink_out_heartbeats"] >= 1  # one as the link opened, then 1 Hz


def _strip_odometry(route: Path, out: Path) -> Path:
    """A copy of ``route`` whose telemetry has no odometry columns (GPS deltas offline)."""
    shutil.copytree(route, out)
    table = rows(route / "route" / "telemetry.csv")
    keep = [k for k in table[0] if not k.startswith("odom_")]
    with open(out / "route" / "telemetry.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, keep, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(table)
    return out


def _send_track(route: Path, port: int, stop: threading.Event) -> threading.Thread:
    """Send the route's track as LOCAL_POSITION_NED + ATTITUDE (boot time = route time),
    and the autopilot's HEARTBEAT, over and over until ``stop``."""
    from mafs_tools.geo import local_offsets_m

    table = rows(route / "route" / "telemetry.csv")
    lat = np.array([float(r["lat"]) for r in table])
    lon = np.array([float(r["lon"]) for r in table])
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=lon[0], lat0=lat[0])
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)

    def send() -> None:
        while not stop.is_set():
            for i, r in enumerate(table):
                boot_ms = round(float(r["time_s"]) * 1000)
                link.mav.local_position_ned_send(
                    boot_ms, north[i], east[i], -float(r["alt_m"]), 0, 0, 0
                )
                link.mav.attitude_send(boot_ms, 0, 0, math.radians(float(r["yaw_deg"])), 0, 0, 0)
            link.mav.heartbeat_send(2, 3, 81, 0, 4)  # ArduPilot, a quadrotor, active
            time.sleep(0.05)
        link.close()

    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    return thread


def _gap_to_offline(
    tmp_path: Path,
) -> tuple[list[dict[str, str]], list[dict[str, str]], NDArray[np.float64]]:
    """The rows of ``tmp_path/online`` and ``tmp_path/offline``'s trajectory.csv and the
    horizontal distance (m) between them frame by frame."""
    from localization.scored import horizontal_errors_m

    online = rows(tmp_path / "online" / "trajectory.csv")
    reference = rows(tmp_path / "offline" / "trajectory.csv")
    gap = horizontal_errors_m(
        lat=np.array([float(r["lat"]) for r in online]),
        lon=np.array([float(r["lon"]) for r in online]),
        true_lat=np.array([float(r["lat"]) for r in reference]),
        true_lon=np.array([float(r["lon"]) for r in reference]),
    )
    return online, reference, gap


def _online_beside_offline(
    route: Path, tmp_path: Path, send: Callable[[Path, int, threading.Event], threading.Thread]
) -> tuple[list[dict[str, str]], list[dict[str, str]], np.ndarray, dict[str, Any]]:
    """``mafs run`` of ``route``'s masks with MAVLink telemetry that ``send(route, port,
    stop)`` sends, and ``mafs localize`` of the same route: both trajectories, their gap
    (:func:`_gap_to_offline`) and the run's ``online.json``."""
    port, stop = free_udp_port(), threading.Event()
    sender = send(route, port, stop)
    try:
        args = ["run", "--source", str(route), "--masks", "--speed", "max", *FILTER,
                "--mavlink", f"udpin:127.0.0.1:{port}", "--mavlink-clock", "boot",
                "--out", str(tmp_path / "online"), "--quiet"]  # fmt: skip
        assert main(args) == 0
    finally:
        stop.set()
        sender.join(5)
    offline = ["localize", str(route), "--masks", *FILTER, "--out", str(tmp_path / "offline")]
    assert main([*offline, "--quiet", "--no-plots"]) == 0
    online, reference, gap = _gap_to_offline(tmp_path)
    return online, reference, gap, json.loads((tmp_path / "online" / "online.json").read_text())


def test_mavlink_telemetry_gives_the_offline_trajectory(clean_route: Path, tmp_path: Path) -> None:
    route = _strip_odometry(clean_route, tmp_path / "route")
    online, reference, gap, summary = _online_beside_offline(route, tmp_path, _send_track)
    assert len(online) == len(reference) == 21
    # MAVLink carries float32 metres: the odometry differs by < 1 mm per step
    assert np.median(gap) < 0.5 and gap[-5:].max() < 2.0
    assert summary["mavlink_in_heartbeat_gaps"] == 0  # the autopilot was heard throughout
    assert [r["converged"] for r in online][-5:] == [r["converged"] for r in reference][-5:]


def _global_route(route: Path, out: Path) -> Path:
    """A copy of ``route`` without odometry columns whose compass reads the flown yaw (the
    one heading a GLOBAL_POSITION_INT carries serves as both, as offline)."""
    copy = _strip_odometry(route, out)
    table = rows(copy / "route" / "telemetry.csv")
    for r in table:
        r["compass_yaw_deg"] = r["yaw_deg"]
    with open(copy / "route" / "telemetry.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, list(table[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(table)
    return copy


def _send_global_track(route: Path, port: int, stop: threading.Event) -> threading.Thread:
    """Send the route's track as GLOBAL_POSITION_INT only (lat/lon, relative_alt, hdg at
    boot time = route time), over and over until ``stop``."""
    table = rows(route / "route" / "telemetry.csv")
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)

    def send() -> None:
        while not stop.is_set():
            for r in table:
                link.mav.global_position_int_send(
                    round(float(r["time_s"]) * 1000), round(float(r["lat"]) * 1e7),
                    round(float(r["lon"]) * 1e7), 0, round(float(r["alt_m"]) * 1000), 0, 0, 0,
                    round(float(r["compass_yaw_deg"]) * 100) % 36000,
                )  # fmt: skip
            time.sleep(0.05)
        link.close()

    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    return thread


def test_global_position_telemetry_gives_the_offline_trajectory(
    clean_route: Path, tmp_path: Path
) -> None:
    route = _global_route(clean_route, tmp_path / "route")
    port, stop = free_udp_port(), threading.Event()
    sender = _send_global_track(route, port, stop)
    try:
        args = ["run", "--source", str(route), "--masks", "--speed", "max", *FILTER,
                "--mavlink", f"udpin:127.0.0.1:{port}", "--mavlink-clock", "boot",
                "--yaw-prior", "telemetry,5", "--out", str(tmp_path / "online"), "--quiet"]  # fmt: skip
        assert main(args) == 0
    finally:
        stop.set()
        sender.join(5)
    offline = ["localize", str(route), "--masks", *FILTER, "--yaw-prior", "telemetry,5",
               "--out", str(tmp_path / "offline"), "--quiet", "--no-plots"]  # fmt: skip
    assert main(offline) == 0
    online, reference, gap = _gap_to_offline(tmp_path)
    assert len(online) == len(reference) == 21
    # degE7 positions (~1 cm), mm heights and centidegree headings: < 1 cm per step apart
    assert np.median(gap) < 0.5 and gap[-5:].max() < 2.0
    yaw_gap = [abs((float(a["yaw_deg"]) - float(b["yaw_deg"]) + 180) % 360 - 180)
               for a, b in zip(online, reference, strict=True)]  # fmt: skip
    assert np.median(yaw_gap) < 1.0
    assert [r["converged"] for r in online][-5:] == [r["converged"] for r in reference][-5:]


def test_sigterm_stops_cleanly_and_writes_the_run_folder(clean_route: Path, tmp_path: Path) -> None:
    out, fixes = tmp_path / "live", tmp_path / "fixes.jsonl"
    command = [sys.executable, "-m", "mafs_tools.cli.main", "run", "--source", str(clean_route),
               "--masks", "--speed", "1", *FILTER, "--out", str(out), "--jsonl", str(fixes),
               "--quiet"]  # fmt: skip
    process = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (
        not fixes.exists() or len(fixes.read_text().splitlines()) < 3
    ):
        time.sleep(0.1)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 0, err
    summary = json.loads((out / "online.json").read_text())
    sent = fixes.read_text().splitlines()
    assert 3 <= summary["frames_processed"] == len(sent) < 21
    assert len(rows(out / "trajectory.csv")) == len(sent)


def test_a_frame_that_does_not_decode_is_skipped_and_counted(
    clean_route: Path, tmp_path: Path
) -> None:
    route = tmp_path / "r"
    shutil.copytree(clean_route, route)
    (route / "route" / "000004.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    out = tmp_path / "o"
    args = ["run", "--source", str(route), "--masks", "--speed", "max", "--max-frames", "8"]
    assert main([*args, *FILTER, "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "online.json").read_text())
    assert summary["frames_bad"] == 1 and summary["frames_processed"] == 8
    assert "000004.jpg" not in [r["frame"] for r in rows(out / "trajectory.csv")]


def _video(path: Path, frames: int = 3) -> Path:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 5.0, (64, 48))
    for i in range(frames):
        writer.write(np.full((48, 64, 3), 40 * i, dtype=np.uint8))
    writer.release()
    return path


@pytest.mark.parametrize(
    ("extra", "names"),
    [
        (["--source", "ROUTE"], ["--method swa needs --model"]),
        (["--source", "VIDEO", "--map", "MAP", "--hfov", "80", "--method", "ncc"], ["no odometry"]),
        (
            ["--source", "VIDEO", "--map", "MAP", "--method", "ncc", "--telemetry", "VIDEO"],
            ["no camera model"],
        ),
        (["--source", "ROUTE", "--masks", "--speed", "0"], ["--speed"]),
        (["--source", "ROUTE", "--masks", "--nmea-out", "tcp:x"], ["--nmea-out tcp:x"]),
        (["--source", "ROUTE", "--masks", "--model", "VIDEO"], ["one of --masks or --model"]),
        (["--source", "ROUTE", "--masks", "--vision-origin", "95,10"], ["--vision-origin"]),
        (["--source", "ROUTE", "--masks", "--vision-origin", "60,x"], ["LAT,LON[,ALT_M]"]),
        (["--source", "ROUTE", "--masks", "--mavlink-out-msg", "gps"], ["--mavlink-out-msg"]),
        (["--source", "ROUTE", "--masks", "--mavlink-horizontal", "gps"], ["--mavlink-horizontal"]),
        (
            ["--source", "ROUTE", "--masks", "--mavlink", "tcp:127.0.0.1:1"],
            ["--mavlink tcp:127.0.0.1:1: cannot open"],
        ),
        (
            ["--source", "ROUTE", "--masks", "--mavlink-out", "tcp:127.0.0.1:1"],
            ["--mavlink-out tcp:127.0.0.1:1: cannot open"],
        ),
    ],
    ids=[
        "no masks",
        "no telemetry",
        "no camera",
        "speed 0",
        "bad nmea",
        "masks and model",
        "origin off the globe",
        "origin not numbers",
        "unknown message",
        "unknown horizontal source",
        "mavlink in down",
        "mavlink out down",
    ],
)
def test_bad_input_is_one_line(
    extra: list[str], names: list[str], clean_route: Path, tmp_path: Path, refused
) -> None:
    video = _video(tmp_path / "flight.mp4")
    where = {"ROUTE": str(clean_route), "VIDEO": str(video), "MAP": str(clean_route / "map")}
    args = ["run", *[where.get(a, a) for a in extra], "--out", str(tmp_path / "o")]
    refused(args, [clean_route, video], *names)


def _send_flow_track(route: Path, port: int, stop: threading.Event) -> threading.Thread:
    """Send the route's track as a flow sensor and rangefinder would see it: OPTICAL_FLOW_RAD
    at 20 Hz (the straight line between telemetry rows, in the body frame of the heading
    at each interval's middle, over the height) after ATTITUDE and ALTITUDE, no position,
    over and over until ``stop``."""
    from mafs_tools.geo import local_offsets_m

    table = rows(route / "route" / "telemetry.csv")
    t = np.array([float(r["time_s"]) for r in table])
    lat = np.array([float(r["lat"]) for r in table])
    lon = np.array([float(r["lon"]) for r in table])
    east, north = local_offsets_m(lon=lon, lat=lat, lon0=lon[0], lat0=lat[0])
    yaw = np.unwrap(np.radians([float(r["yaw_deg"]) for r in table]))
    alt = np.array([float(r["alt_m"]) for r in table])
    dt = 0.05
    ticks = np.arange(t[0], t[-1] + dt / 2, dt)
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)

    def send() -> None:
        while not stop.is_set():
            for k, tick in enumerate(ticks):
                link.mav.attitude_send(round(tick * 1000), 0, 0, np.interp(tick, t, yaw), 0, 0, 0)
                link.mav.altitude_send(round(tick * 1e6), 0, 0, 0, np.interp(tick, t, alt), 0, 0)
                if k == 0:
                    continue
                de = np.interp(tick, t, east) - np.interp(tick - dt, t, east)
                dn = np.interp(tick, t, north) - np.interp(tick - dt, t, north)
                middle = float(np.interp(tick - dt / 2, t, yaw))
                forward = de * math.sin(middle) + dn * math.cos(middle)
                right = de * math.cos(middle) - dn * math.sin(middle)
                distance = float(np.interp(tick - dt / 2, t, alt))
                link.mav.optical_flow_rad_send(
                    round(tick * 1e6), 0, round(dt * 1e6), -right / distance,
                    forward / distance, 0.0, 0.0, 0.0, 0, 255, 0, distance,
                )  # fmt: skip
                if k % 20 == 0:
                    time.sleep(0.002)  # no burst bigger than the socket's buffer
            time.sleep(0.05)
        link.close()

    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    return thread


def test_optical_flow_telemetry_gives_the_offline_trajectory(
    clean_route: Path, tmp_path: Path
) -> None:
    """Only a flow sensor and a rangefinder: OPTICAL_FLOW_RAD is the horizontal step (the
    last source, taken when no position comes), and the run is the offline one's."""
    route = _strip_odometry(clean_route, tmp_path / "route")
    online, reference, gap, summary = _online_beside_offline(route, tmp_path, _send_flow_track)
    assert len(online) == len(reference) == 21
    # float32 flow angles and distances: the steps differ by millimetres
    assert np.median(gap) < 0.5 and gap[-5:].max() < 2.0
    assert summary["mavlink_flow_used"] == 20 * 20  # 20 s at 20 Hz, each interval once
    assert summary["mavlink_flow_quality_0"] == 0
    # The run opens its link while the sender is mid-stream: a flow interval that arrives
    # before the link's first ATTITUDE has no heading yet and is (rightly) unusable.
    assert summary["mavlink_flow_unusable"] <= 1


def test_an_autopilot_not_heard_is_in_the_run_summary(
    clean_route: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Telemetry without the autopilot's HEARTBEAT (a router that drops it) for a run of
    more than 3 s: reported at the end and in online.json."""
    route = _global_route(clean_route, tmp_path / "route")
    port, stop = free_udp_port(), threading.Event()
    sender = _send_global_track(route, port, stop)
    try:
        args = ["run", "--source", str(route), "--masks", "--speed", "1", "--max-frames", "5",
                *FILTER, "--mavlink", f"udpin:127.0.0.1:{port}", "--mavlink-clock", "boot",
                "--out", str(tmp_path / "online"), "--quiet"]  # fmt: skip
        assert main(args) == 0
    finally:
        stop.set()
        sender.join(5)
    summary = json.loads((tmp_path / "online" / "online.json").read_text())
    assert summary["mavlink_in_heartbeat_gaps"] == 1 and summary["mavlink_in_lost"] == 0
    assert summary["mavlink_in_heartbeat_longest_gap_s"] > 3.0
    assert (
        "the autopilot's HEARTBEAT went missing 1 time(s) on --mavlink" in capsys.readouterr().err
    )
