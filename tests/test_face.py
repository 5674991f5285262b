"""Face tracking groundwork: the SPE template-matching kernel against OpenCV on real photographs."""
import cv2
import numpy as np
import pytest

from cellsim.apps.face.match import POS, match, match_graph
from cellsim.errors import CellsimError


@pytest.mark.parametrize("photo", ["astronaut", "coffee"])
def test_sqdiff_scores_equal_cv2_match_template(cell, device, photo):
    """500 points' 169 scores each equal cv2.matchTemplate(TM_SQDIFF). The kernel's integers are exact;
    OpenCV's are the same integers up to its floating-point rounding (under 1e-6), so compare to them
    rounded."""
    from skimage import data
    g = cv2.cvtColor(getattr(data, photo)(), cv2.COLOR_RGB2GRAY)
    g = np.ascontiguousarray(g[:, : g.shape[1] // 16 * 16])
    rng = np.random.default_rng(1)
    n = 500
    c = np.stack([rng.integers(0, g.shape[1] - 20, n), rng.integers(0, g.shape[0] - 20, n)], 1)
    off = rng.integers(0, POS, (n, 2))
    t = np.stack([g[y + oy: y + oy + 8, x + ox: x + ox + 8] for (x, y), (ox, oy) in zip(c, off)])
    got = match(cell, g, t, c, device=device)
    want = np.stack([cv2.matchTemplate(g[y:y + 20, x:x + 20], tt, cv2.TM_SQDIFF) for (x, y), tt in zip(c, t)])
    assert np.abs(want - np.rint(want)).max() < 1e-6
    assert np.array_equal(got, np.rint(want))
    best = np.array([np.unravel_index(s.argmin(), s.shape) for s in got])   # the template's true place
    assert (best == off[:, ::-1]).mean() > 0.95


def test_matching_is_timed_and_refuses_windows_outside_the_frame(cell, pc):
    from cellsim.sim import simulate, summarise
    g = np.zeros((64, 64), np.uint8)
    t = np.zeros((3, 8, 8), np.uint8)
    graph, _ = match_graph(cell, g, t, np.array([[0, 0], [17, 30], [44, 44]]))
    for m in (cell, pc):
        s = summarise(simulate(graph, m))
        assert s["ms_total"] > 0 and s["bound_by"]
    with pytest.raises(CellsimError, match="point 1 at .* leaves the 64x64 frame"):
        match_graph(cell, g, t, np.array([[0, 0], [50, 0], [1, 1]]))
