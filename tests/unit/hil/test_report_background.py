"""The sites figure's background: the map, and past its edge the mirror image the lander flew over."""

from __future__ import annotations

import numpy as np
import pytest

from hil.report import _background


@pytest.mark.parametrize("outside", ["mirror", "constant"])
def test_the_background_past_the_edge_is_the_mirrored_map_or_nothing(outside: str, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(tmp_path))
    ident = {"scenario": "paper-digital", "surface_seed": 1,
             "overrides": ["surface.spacing_m=1.0", f"camera.outside={outside}"]}
    inner = _background(ident, (-100.0, 100.0, -100.0, 100.0))
    assert inner is not None
    r, u, extent, grid = inner
    assert extent == pytest.approx((-100.0, 100.0, -100.0, 100.0), abs=1.0)
    past = _background(ident, (-100.0, 100.0, 150.0, 310.0))  # east edge at about 228 m
    assert past is not None
    r2, u2, extent2, grid2 = past
    if outside == "mirror":
        assert grid2 is not None and extent2[1] > grid2[1]
        assert extent2[1] == pytest.approx(310.0, abs=1.0)
        # a column k metres past the edge is the column k metres inside it
        edge_col = int(round(grid2[1] - extent2[0]))
        for k in (3, 20, 60):
            assert np.array_equal(r2[:, edge_col + k], r2[:, edge_col - k])
            assert np.array_equal(u2[:, edge_col + k], u2[:, edge_col - k])
    else:
        assert grid2 is None and extent2[1] <= 231.0  # stops at the grid
