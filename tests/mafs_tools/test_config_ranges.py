"""The generic range mechanism of mafs_tools.config: ``Annotated[float, Range(...)]``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import pytest

from mafs_tools.config import Range, Share, build, check_ranges, number_problems, parse_set
from mafs_tools.errors import ConfigError


@dataclass
class Inner:
    share: Share = 0.5
    sigma: Annotated[tuple[float, float], Range(0.0, 10.0, low_open=True)] = (1.0, 2.0)


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    items: list[Inner] = field(default_factory=lambda: [Inner(), Inner()])
    free: float = 1.0


def test_a_range_is_declared_on_the_type_and_checked_generically() -> None:
    """The mechanism other configs use: ``Annotated[float, Range(...)]`` on any dataclass
    field, nested or in a list of dataclasses, with or without ``build``."""
    assert list(number_problems(Outer())) == []
    bad = Outer(inner=Inner(share=1.5), items=[Inner(), Inner(sigma=(0.0, 1.0))], free=-1e300)
    assert list(number_problems(bad)) == [
        ("inner.share", "must be in [0, 1], got 1.5"),
        ("items.1.sigma", "must be in (0, 10], got (0.0, 1.0)"),
    ]
    with pytest.raises(ConfigError, match=r"^--set: items.1.share must be in \[0, 1\]"):
        build(Outer, parse_set(["items.1.share=2"]))
    with pytest.raises(ConfigError, match=r"^--set: free: expected a finite number"):
        build(Outer, parse_set(["free=.inf"]))
    with pytest.raises(ConfigError, match=r"^Outer.inner.share must be in \[0, 1\]"):
        check_ranges(bad)


@pytest.mark.parametrize(
    ("bounds", "inside", "outside", "text"),
    [
        (Range(0.0), [0.0, 1e9], [-1e-9], ">= 0"),
        (Range(0.0, low_open=True, unit="m"), [1e-9], [0.0, -1.0], "> 0 m"),
        (Range(high=5.0, high_open=True), [-1e9, 4.9], [5.0], "< 5"),
        (Range(0.0, 1.0), [0.0, 1.0], [-0.1, 1.1], "in [0, 1]"),
        (
            Range(-90.0, 90.0, low_open=True, high_open=True, unit="deg"),
            [0.0],
            [90.0],
            "in (-90, 90) deg",
        ),
    ],
)
def test_a_range_says_what_it_holds(
    bounds: Range, inside: list[float], outside: list[float], text: str
) -> None:
    assert bounds.describe() == text
    assert all(bounds.contains(v) for v in inside)
    assert not any(bounds.contains(v) for v in outside)
