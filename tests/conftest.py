import os
import shutil
import tempfile
from pathlib import Path

import pytest

from cellsim.machine import load_machine

_SUITE_CACHE = None


def pytest_configure(config):
    """The suite builds everything it caches afresh, in a folder of its own, never the user's
    ``~/.cache/cellsim``: a test cannot pass on a cache an older version of the code built, nor leave its
    own builds behind. Only the downloads are shared, copied in: they are pinned by SHA-256 and checked on
    use. ``CELLSIM_TEST_CACHE=DIR`` names a folder to keep and reuse instead (for quick local reruns)."""
    global _SUITE_CACHE
    user = Path(os.environ.get("CELLSIM_CACHE", Path.home() / ".cache" / "cellsim"))
    keep = os.environ.get("CELLSIM_TEST_CACHE")
    folder = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="cellsim-suite-cache-"))
    folder.mkdir(parents=True, exist_ok=True)
    if (user / "downloads").is_dir() and not (folder / "downloads").exists():
        shutil.copytree(user / "downloads", folder / "downloads")
    os.environ["CELLSIM_CACHE"] = str(folder)
    _SUITE_CACHE = None if keep else folder


def pytest_unconfigure(config):
    if _SUITE_CACHE is not None:
        shutil.rmtree(_SUITE_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def cell():
    return load_machine("cell-be")


@pytest.fixture(scope="session")
def pc():
    return load_machine("opteron280x2")


@pytest.fixture(scope="session")
def device():
    """The PoCL device; tests that need OpenCL take this fixture."""
    from cellsim.runtime import get_device
    return get_device()


@pytest.fixture(scope="session")
def small(cell):
    """The motion capture at small scale: 1,500 poses, a coarse tree, 8 frames of the held-out turn."""
    from cellsim.apps.mocap.pipeline import Config, track
    return track(cell, Config(clip="69_17", poses=1500, thresholds=(0.25, 0.15, 0.08), frames=8), progress=False)


@pytest.fixture(scope="session")
def turn(cell):
    """The held-out turn for the quality checks: 3,000 poses (at 1,500 the first frame's leaf is decided by
    silhouette distances 0.01 apart, so the error moved between 16 and 48 mm with the body's decimation;
    docs/MOCAP.md), the coarse tree, 8 frames."""
    from cellsim.apps.mocap.pipeline import Config, track
    return track(cell, Config(clip="69_17", poses=3000, thresholds=(0.25, 0.15, 0.08), frames=8), progress=False)


@pytest.fixture
def machine_file(tmp_path):
    """Write a variant of the built-in cell-be TOML with one line replaced (or removed) and return its path."""
    from cellsim.machine import MACHINE_DIR
    base = (MACHINE_DIR / "cell-be.toml").read_text()

    def make(old: str, new: str | None) -> str:
        assert old in base, old
        text = base.replace(old, new if new is not None else "", 1)
        p = tmp_path / "variant.toml"
        p.write_text(text)
        return str(p)
    return make


def _oclgrind_missing():
    from cellsim.cost.counter import missing
    return missing()


@pytest.fixture(scope="session")
def oclgrind():
    """Skip (or, with CELLSIM_REQUIRE_OCLGRIND=1 as in CI, fail) when Oclgrind cannot run here."""
    import os
    lack = _oclgrind_missing()
    if lack:
        msg = f"Oclgrind unavailable: needs {', '.join(lack)} (make tools installs them as root)"
        if os.environ.get("CELLSIM_REQUIRE_OCLGRIND") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return True


STOP_ERROR = "face: the pose fit is singular with 3 points"


@pytest.fixture
def face_stops_at_frame_3(monkeypatch):
    """The face tracker fails on the clip's third tracked frame (as a singular pose fit would); returns the
    error's text."""
    from cellsim.apps.face.track import Tracker
    from cellsim.errors import CellsimError
    real = Tracker.step
    calls = {"n": 0}

    def step(self, rgb):
        calls["n"] += 1
        if calls["n"] == 3:
            raise CellsimError(STOP_ERROR)
        return real(self, rgb)
    monkeypatch.setattr(Tracker, "step", step)
    return STOP_ERROR
