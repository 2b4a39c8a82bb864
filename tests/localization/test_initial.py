"""Initialisers: each covers what it promises."""

from __future__ import annotations

from collections.abc import Callable

import torch

from localization import initial
from localization.maps import SemanticMap


def test_initialisers_cover_what_they_promise(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator]
) -> None:
    smap = tiny_map
    g = seeded()
    u = initial.uniform(5000, smap, (100, 300), g)
    assert float(u.col.min()) >= 0 and float(u.col.max()) <= 300
    assert float(u.alt.min()) >= 100 and float(u.alt.max()) <= 300
    assert float(u.yaw.max()) > 350
    layered = initial.layered(4000, smap, (100, 400), g, layers=4)
    assert sorted(set(layered.alt.tolist())) == [100.0, 200.0, 300.0, 400.0]
    sem = initial.semantic(3000, smap, (100, 300), g, centre_class=1)
    assert len(sem) == 3000
    cls = smap.labels[sem.row.long(), sem.col.long()]
    assert (cls == 1).all()
    p = initial.prior(
        5000,
        smap,
        (100, 300),
        g,
        pose=initial.PriorPose(col=150, row=100, alt=200, yaw=30),
        sigma_m=10,
    )
    assert abs(float(p.col.mean()) - 150) < 1 and abs(float(p.alt.mean()) - 200) < 1


def test_a_uniform_draw_keeps_to_its_yaw_range_across_north(
    tiny_map: SemanticMap, seeded: Callable[..., torch.Generator]
) -> None:
    u = initial.uniform(5000, tiny_map, (100, 300), seeded(), yaw_range=(340.0, 40.0))
    offset = torch.remainder(u.yaw - 0.0 + 180.0, 360.0) - 180.0  # centred on north
    assert float(offset.min()) >= -20.0 and float(offset.max()) <= 20.0
    assert float(offset.min()) < -19.0 and float(offset.max()) > 19.0  # all of it
    assert float(u.yaw.min()) >= 0.0 and float(u.yaw.max()) < 360.0
