from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from localization import adaptive, init
from localization.likelihood import LikelihoodParams, inverse_square, temper
from localization.maps import SemanticMap
from localization.models.motion import MotionNoise, Odometry, predict
from localization.state import Particles, effective_sample_size
from mafs_tools.geo import Bounds, MapGeoref


def _particles(n: int, yaw: float) -> Particles:
    z = torch.zeros(n)
    return Particles(z + 100, z + 100, z + 200, z + yaw, z)


def _gen(seed: int = 0) -> torch.Generator:
    g = torch.Generator()
    g.manual_seed(seed)
    return g


def test_motion_is_applied_in_each_particle_frame_and_unbiased() -> None:
    mpp = 0.5
    noise = MotionNoise(position_m=3.0, relative=0.0, altitude_m=1.0, yaw_deg=1.0)
    odo = Odometry(forward_m=10.0, right_m=2.0, dyaw_deg=5.0, dalt_m=-3.0)
    east_facing = predict(_particles(20000, 90.0), odo, noise, mpp, _gen())
    # Yaw 90 (east): forward is +col, right is +row (south).
    assert float(east_facing.col.mean() - 100) * mpp == pytest.approx(10.0, abs=0.1)
    assert float(east_facing.row.mean() - 100) * mpp == pytest.approx(2.0, abs=0.1)
    assert float(east_facing.alt.mean()) == pytest.approx(197.0, abs=0.05)
    assert float(east_facing.yaw.mean()) == pytest.approx(95.0, abs=0.05)
    assert float(east_facing.col.std()) * mpp == pytest.approx(3.0, abs=0.1)
    north_facing = predict(_particles(20000, 0.0), odo, noise, mpp, _gen(1))
    assert float(north_facing.row.mean() - 100) * mpp == pytest.approx(-10.0, abs=0.1)
    assert float(north_facing.col.mean() - 100) * mpp == pytest.approx(2.0, abs=0.1)


def _tiny_map() -> SemanticMap:
    labels = np.zeros((200, 300), dtype=np.uint8)
    labels[50:100, 50:120] = 1
    labels[:, 200:210] = 2
    georef = MapGeoref(300, 200, Bounds(24.94, 60.17, 24.945, 60.1725))
    return SemanticMap.build(labels, georef, resolution_m=georef.meters_per_pixel, clip_m=100)


def test_distance_fields_measure_distance_to_each_class() -> None:
    smap = _tiny_map()
    building = smap.interior[1].numpy()
    assert building[75, 85] == 0
    assert building[75, 130] == 11  # 11 px east of the building's last column (119)
    road = smap.interior[2].numpy()
    assert road[10, 190] == 10
    water = smap.interior[4].numpy()
    assert (water == smap.clip_px).all()  # no water on the map


def test_initialisers_cover_what_they_promise() -> None:
    smap = _tiny_map()
    g = _gen()
    u = init.uniform(5000, smap, (100, 300), g)
    assert float(u.col.min()) >= 0 and float(u.col.max()) <= 300
    assert float(u.alt.min()) >= 100 and float(u.alt.max()) <= 300
    assert float(u.yaw.max()) > 350
    layered = init.layered(4000, smap, (100, 400), g, layers=4)
    assert sorted(set(layered.alt.tolist())) == [100.0, 200.0, 300.0, 400.0]
    sem = init.semantic(3000, smap, (100, 300), g, centre_class=1)
    assert len(sem) == 3000
    cls = smap.labels[sem.row.long(), sem.col.long()]
    assert (cls == 1).all()
    p = init.prior(
        5000,
        smap,
        (100, 300),
        g,
        pose=init.PriorPose(col=150, row=100, alt=200, yaw=30),
        sigma_m=10,
    )
    assert abs(float(p.col.mean()) - 150) < 1 and abs(float(p.alt.mean()) - 200) < 1


def test_kld_needs_more_particles_for_a_wider_cloud() -> None:
    smap = _tiny_map()
    wide = init.uniform(5000, smap, (100, 300), _gen())
    tight = init.prior(
        5000,
        smap,
        (100, 300),
        _gen(),
        pose=init.PriorPose(col=150, row=100, alt=200, yaw=30),
        sigma_m=2,
        sigma_alt_m=2,
        sigma_yaw_deg=2,
    )
    assert adaptive.kld_count(wide, smap.meters_per_pixel) > adaptive.kld_count(
        tight, smap.meters_per_pixel
    )
    assert adaptive.shrink(5000) == 4000 and adaptive.shrink(1100) == 1000


def test_tempering_keeps_the_ess_target() -> None:
    log_w = torch.zeros(1000)
    costs = torch.linspace(0, 50, 1000)
    ll = inverse_square(costs, LikelihoodParams(gamma=1.0)) * 20
    beta = temper(log_w, ll, 0.3)
    assert 0 < beta < 1
    assert effective_sample_size(log_w + beta * ll) >= 0.3 * 1000 - 1
    assert temper(log_w, torch.zeros(1000), 0.3) == 1.0
    assert math.isclose(Particles(log_w, log_w, log_w, log_w, log_w).ess(), 1000, rel_tol=1e-6)


def test_border_holds_the_off_map_cost() -> None:
    smap = _tiny_map()
    assert smap.fields.shape[1:] == (202, 302)
    assert int(smap.fields[:, 0, :].min()) == smap.outside_px == round(1.5 * smap.clip_px)
