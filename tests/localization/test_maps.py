"""Distance fields built by tiles and memory-mapped equal the whole-map transform."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from localization import maps
from localization.maps import MODEL_CLASSES, SemanticMap, distance_fields, downsample_labels
from localization.measurement.swa import swa_costs
from localization.observation import Observation
from localization.state import Particles
from mafs_tools.geo import Bounds, MapGeoref


def _whole_map_fields(work: np.ndarray, clip_px: int, outside_px: int) -> np.ndarray:
    """The fields as one transform over the whole map (the definition)."""
    height, width = work.shape
    fields = np.full((len(MODEL_CLASSES), height + 2, width + 2), outside_px, dtype=np.uint8)
    for channel, klass in enumerate(MODEL_CLASSES):
        present = work == klass
        if not present.any():
            fields[channel, 1:-1, 1:-1] = clip_px
            continue
        distance = cv2.distanceTransform(
            (~present).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
        )
        fields[channel, 1:-1, 1:-1] = np.minimum(np.round(distance), clip_px).astype(np.uint8)
    return fields


def _sparse_labels(seed: int, height: int, width: int) -> np.ndarray:
    """Ground with scattered blobs of the other classes (large class-free gaps, so tiles
    with a class absent from their whole window occur) and no water at all."""
    rng = np.random.default_rng(seed)
    labels = np.zeros((height, width), dtype=np.uint8)
    for klass in (1, 2, 3):
        for _ in range(6):
            r, c = rng.integers(0, height), rng.integers(0, width)
            labels[r : r + rng.integers(1, 12), c : c + rng.integers(1, 12)] = klass
    return labels


@pytest.mark.parametrize(("seed", "tile_px", "clip_px"), [(0, 37, 10), (1, 50, 25), (2, 64, 3)])
def test_tiled_fields_equal_the_whole_map_transform(seed: int, tile_px: int, clip_px: int) -> None:
    work = _sparse_labels(seed, 181, 263)
    expected = _whole_map_fields(work, clip_px, round(1.5 * clip_px))
    tiled = distance_fields(work, clip_px, round(1.5 * clip_px), tile_px=tile_px)
    assert int(np.abs(tiled.astype(int) - expected.astype(int)).max()) == 0
    assert (expected[1:4] < clip_px).any() and (expected == clip_px).any()
    assert (expected[4, 1:-1, 1:-1] == clip_px).all()  # no water anywhere


def test_strip_downsampling_equals_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    labels = _sparse_labels(3, 90, 70)
    one_pass = downsample_labels(labels, 3)
    monkeypatch.setattr(maps, "_STRIP_BLOCKS", 4)  # 30 output rows: 8 strips
    assert np.array_equal(downsample_labels(labels, 3), one_pass)
    assert one_pass.shape == (30, 23)


def test_memory_mapped_fields_give_identical_costs(tmp_path: Path) -> None:
    labels = _sparse_labels(4, 200, 240)
    georef = MapGeoref(240, 200, Bounds(24.94, 60.17, 24.944, 60.1716))
    mpp = georef.meters_per_pixel
    in_ram = SemanticMap.build(labels, georef, resolution_m=mpp, clip_m=8 * mpp)
    path = tmp_path / "fields" / "fields.npy"
    mapped = SemanticMap.build(labels, georef, resolution_m=mpp, clip_m=8 * mpp, fields_path=path)
    assert path.is_file() and not list(path.parent.glob(".*partial"))
    assert str(path) in Path("/proc/self/maps").read_text()  # paged from the file
    assert torch.equal(mapped.fields, in_ram.fields)
    assert np.array_equal(np.load(path), in_ram.fields.numpy())
    assert np.array_equal(np.load(path.with_name("fields.labels.npy")), in_ram.labels)
    assert np.array_equal(mapped.labels, in_ram.labels)
    rng = np.random.default_rng(0)
    n, k = 3000, 200
    obs = Observation(
        torch.as_tensor(rng.uniform(-0.5, 0.5, k), dtype=torch.float32),
        torch.as_tensor(rng.uniform(-0.4, 0.4, k), dtype=torch.float32),
        torch.as_tensor(rng.integers(0, 5, k)),
        torch.full((k,), 1.0 / k),
        torch.empty(0),
        1.0,
    )
    particles = Particles(
        torch.as_tensor(rng.uniform(-20, 260, n), dtype=torch.float32),
        torch.as_tensor(rng.uniform(-20, 220, n), dtype=torch.float32),
        torch.as_tensor(rng.uniform(10, 60, n), dtype=torch.float32),
        torch.as_tensor(rng.uniform(0, 360, n), dtype=torch.float32),
        torch.zeros(n),
    )
    costs_mapped = swa_costs(particles, obs, mapped)
    costs_ram = swa_costs(particles, obs, in_ram)
    assert float((costs_mapped - costs_ram).abs().max()) == 0.0
    assert float(costs_ram.max()) > float(costs_ram.min()) + 1


def test_distance_fields_measure_distance_to_each_class(tiny_map: SemanticMap) -> None:
    smap = tiny_map
    building = smap.interior[1].numpy()
    assert building[75, 85] == 0
    assert building[75, 130] == 11  # 11 px east of the building's last column (119)
    road = smap.interior[2].numpy()
    assert road[10, 190] == 10
    water = smap.interior[4].numpy()
    assert (water == smap.clip_px).all()  # no water on the map


def test_border_holds_the_off_map_cost(tiny_map: SemanticMap) -> None:
    smap = tiny_map
    assert smap.fields.shape[1:] == (202, 302)
    assert int(smap.fields[:, 0, :].min()) == smap.outside_px == round(1.5 * smap.clip_px)


def test_cached_fields_are_built_once_then_mapped_with_the_same_values(tmp_path: Path) -> None:
    labels = _sparse_labels(5, 121, 151)
    georef = MapGeoref(151, 121, Bounds(24.94, 60.17, 24.9425, 60.171))
    mpp = georef.meters_per_pixel
    # 2 x 2 blocks of an odd-sized map: the working grid's cropped bounds are checked too
    in_ram = SemanticMap.build(labels, georef, resolution_m=2 * mpp, clip_m=10 * mpp)
    cache = tmp_path / "cache"
    built = SemanticMap.cached(cache, labels, georef, resolution_m=2 * mpp, clip_m=10 * mpp)
    files = sorted(cache.iterdir())
    assert [f.suffixes[-2:] for f in files] == [[".json"], [".labels", ".npy"], [".npy"]]
    stamps = [f.stat().st_mtime_ns for f in files]
    again = SemanticMap.cached(cache, labels, georef, resolution_m=2 * mpp, clip_m=10 * mpp)
    assert [f.stat().st_mtime_ns for f in files] == stamps  # mapped, not rebuilt
    assert str(files[2]) in Path("/proc/self/maps").read_text()  # the fields, paged
    for smap in (built, again):
        assert torch.equal(smap.fields, in_ram.fields)
        assert np.array_equal(smap.labels, in_ram.labels)
        assert smap.georef == in_ram.georef
        assert (smap.factor, smap.clip_px, smap.outside_px) == (
            in_ram.factor,
            in_ram.clip_px,
            in_ram.outside_px,
        )
    other = labels.copy()
    other[0, 0] = 3  # another map (one pixel): another key, its own files
    SemanticMap.cached(cache, other, georef, resolution_m=2 * mpp, clip_m=10 * mpp)
    assert len(list(cache.iterdir())) == 6
    SemanticMap.cached(cache, labels, georef, resolution_m=2 * mpp, clip_m=12 * mpp)
    assert len(list(cache.iterdir())) == 9  # other settings: other fields


def _cache_map() -> tuple[np.ndarray, MapGeoref, float]:
    labels = _sparse_labels(6, 60, 80)
    georef = MapGeoref(80, 60, Bounds(24.94, 60.17, 24.9413, 60.1705))
    return labels, georef, georef.meters_per_pixel


def _entry(cache: Path) -> tuple[Path, Path, Path]:
    """(fields, labels, index) files of the one cache entry in ``cache``."""
    fields = next(p for p in cache.glob("fields-*.npy") if not p.name.endswith(".labels.npy"))
    return fields, fields.with_name(f"{fields.stem}.labels.npy"), fields.with_suffix(".json")


def _random_bytes(path: Path) -> None:
    """Same shape and type, other contents (the red team's cache poisoning)."""
    array = np.load(path, mmap_mode="r+")
    array[:] = np.random.default_rng(1).integers(0, 255, array.shape, dtype=np.uint8)
    array.flush()


def _one_byte(path: Path) -> None:
    array = np.load(path, mmap_mode="r+")
    array.reshape(-1)[array.size // 2] ^= 1
    array.flush()


DAMAGE = {
    "fields tampered (same shape)": lambda f, lab, idx: _random_bytes(f),
    "one bit of the fields": lambda f, lab, idx: _one_byte(f),
    "labels tampered": lambda f, lab, idx: _random_bytes(lab),
    "fields of another shape": lambda f, lab, idx: np.save(f, np.zeros((5, 3, 3), np.uint8)),
    "fields not an npy file": lambda f, lab, idx: f.write_bytes(b"not an npy file"),
    "fields cut short": lambda f, lab, idx: f.write_bytes(f.read_bytes()[:-100]),
    "fields deleted": lambda f, lab, idx: f.unlink(),
    "index not JSON": lambda f, lab, idx: idx.write_text("{"),
    "index of another version": lambda f, lab, idx: idx.write_text('{"version": 1}'),
    "fields a symlink to a copy": lambda f, lab, idx: (
        f.rename(f.with_name("copy")),
        f.symlink_to(f.with_name("copy")),
    ),
}
"""Ways a cache entry is damaged or tampered with after it was built."""


@pytest.mark.parametrize("damage", DAMAGE.values(), ids=DAMAGE.keys())
def test_a_cache_entry_that_fails_its_digests_is_rebuilt_never_used(
    tmp_path: Path, damage: object, caplog: pytest.LogCaptureFixture
) -> None:
    labels, georef, mpp = _cache_map()
    in_ram = SemanticMap.build(labels, georef, resolution_m=mpp, clip_m=6 * mpp)
    SemanticMap.cached(tmp_path, labels, georef, resolution_m=mpp, clip_m=6 * mpp)
    fields, label_file, index = _entry(tmp_path)
    damage(fields, label_file, index)  # type: ignore[operator]
    logger = logging.getLogger("localization.maps")  # the CLI may have detached it
    logger.addHandler(caplog.handler)
    try:
        with caplog.at_level(logging.WARNING, logger="localization"):
            again = SemanticMap.cached(tmp_path, labels, georef, resolution_m=mpp, clip_m=6 * mpp)
    finally:
        logger.removeHandler(caplog.handler)
    assert torch.equal(again.fields, in_ram.fields)
    assert np.array_equal(again.labels, in_ram.labels)
    assert "building them again" in caplog.text
    assert not fields.is_symlink()  # replaced by a file of its own, by rename
    assert np.array_equal(np.load(fields), in_ram.fields.numpy())
    assert not list(tmp_path.glob(".*"))  # no temporary left


def test_planted_symlinks_are_never_written_through(tmp_path: Path) -> None:
    """The critical one: another user plants symlinks to a victim file at every name the
    cache could write (the old predictable ``.fields-<key>.npy.<pid>.partial``, and the
    final names); the victim outside the cache stays as it was."""
    import os

    labels, georef, mpp = _cache_map()
    probe = tmp_path / "probe"
    SemanticMap.cached(probe, labels, georef, resolution_m=mpp, clip_m=6 * mpp)
    names = [p.name for p in _entry(probe)]
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"VICTIM-CONTENT-DO-NOT-TOUCH\n")
    cache = tmp_path / "cache"
    cache.mkdir()
    pid = os.getpid()
    for name in names:
        (cache / name).symlink_to(victim)
        for n in range(pid - 50, pid + 50):
            (cache / f".{name}.{n}.partial").symlink_to(victim)
            (cache / f".{name}.{n}.part").symlink_to(victim)
    smap = SemanticMap.cached(cache, labels, georef, resolution_m=mpp, clip_m=6 * mpp)
    assert victim.read_bytes() == b"VICTIM-CONTENT-DO-NOT-TOUCH\n"
    in_ram = SemanticMap.build(labels, georef, resolution_m=mpp, clip_m=6 * mpp)
    assert torch.equal(smap.fields, in_ram.fields)
    assert all(not (cache / name).is_symlink() for name in names)


def test_a_full_disk_is_an_output_error_with_no_partial_file(tmp_path: Path) -> None:
    """RLIMIT_FSIZE stands for a full disk (EFBIG, as ENOSPC): the space is allocated
    before the file is mapped, so the write fails with an error, not a SIGBUS."""
    import subprocess
    import sys

    script = f"""
import resource, signal, sys
import numpy as np
from localization.maps import SemanticMap
from mafs_tools.geo import Bounds, MapGeoref
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))
labels = np.zeros((300, 400), np.uint8)
georef = MapGeoref(400, 300, Bounds(24.94, 60.17, 24.947, 60.1727))
try:
    SemanticMap.cached(__import__("pathlib").Path({str(tmp_path)!r}), labels, georef,
                       resolution_m=georef.meters_per_pixel, clip_m=5.0)
except OSError as exc:  # OutputError is one
    print(type(exc).__name__, exc)
    sys.exit(2)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    assert done.stdout.startswith("OutputError ")
    assert "cannot write: File too large" in done.stdout
    assert str(tmp_path) in done.stdout and "\n" not in done.stdout.strip()
    assert list(tmp_path.iterdir()) == []  # nothing partial, nothing that looks complete
