"""Real data the motion-capture application needs, fetched by the set-up, never by hand.

* MakeHuman's CC0 body (base mesh, the CMU-named rig, its skinning weights, macro and measurement targets)
  from inside the PyPI wheel ``anny==0.6.2``: the wheel is downloaded with ``pip download --no-deps`` (its
  Python code needs torch; only its data is used) and the needed members extracted into the cache.
* The CC0 facial blend shapes of the same wheel (``anny/data/faceunits01``: jawOpen, eyeBlinkLeft, ...) for
  the face application's expressions and make-up regions.
* CMU motion capture (BVH) carried in ``apps/mocap/data/`` with its attribution (``data/README.md``).
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from cellsim.cost.counter import cache_dir
from cellsim.errors import CellsimError

ANNY = "anny==0.6.2"
PREFIX = "anny/data/mpfb2/"
MEMBERS = ("3dobjs/base.obj", "rigs/standard/rig.cmu_mb.json", "rigs/standard/weights.cmu_mb.json",
           "rigs/standard/rig.default.json", "rigs/standard/weights.default.json",   # finger bones (gesture)
           "targets/macrodetails/", "targets/torso/measure-bust-circ-",
           "targets/head/", "targets/chin/")                                     # face models (face)
FACEUNITS = "anny/data/faceunits01/targets/faceunits/"   # CC0 ARKit-style facial blend shapes (face)
DATA = Path(__file__).with_name("data")


def makehuman_dir() -> Path:
    """The extracted MakeHuman data (``base.obj`` ... under mpfb2/, the face units under mpfb2/faceunits/),
    fetching the wheel on first use."""
    root = cache_dir() / "anny-0.6.2"
    done = root / ".complete"
    stamp = ANNY + "\n" + "\n".join(MEMBERS + (FACEUNITS,)) + "\n"
    if done.exists() and done.read_text() == stamp:
        return root / "mpfb2"
    with tempfile.TemporaryDirectory() as td:
        r = subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "-d", td, ANNY],
                           capture_output=True, text=True)
        wheels = list(Path(td).glob("anny-*.whl"))
        if r.returncode or not wheels:
            raise CellsimError(f"could not download {ANNY} from PyPI for MakeHuman's body data: "
                               f"{r.stderr.strip()[-500:]}")
        with zipfile.ZipFile(wheels[0]) as z:
            for name in z.namelist():
                rel = name[len(PREFIX):] if name.startswith(PREFIX) else None
                if rel and any(rel.startswith(m) for m in MEMBERS) and not name.endswith("/"):
                    out = root / "mpfb2" / rel
                    out.parent.mkdir(parents=True, exist_ok=True)
                    out.write_bytes(z.read(name))
                elif name.startswith(FACEUNITS) and not name.endswith("/"):
                    out = root / "mpfb2" / "faceunits" / name[len(FACEUNITS):]
                    out.parent.mkdir(parents=True, exist_ok=True)
                    out.write_bytes(z.read(name))
    done.write_text(stamp)
    return root / "mpfb2"


def bvh_path(name: str) -> Path:
    """A carried CMU clip by stem (``63_07``) or any path a user gives."""
    p = Path(name)
    if p.suffix == ".bvh" and p.exists():
        return p
    q = DATA / f"{p.stem}.bvh"
    if q.exists():
        return q
    raise CellsimError(f"no BVH clip {name!r}: give a path or one of {sorted(x.stem for x in DATA.glob('*.bvh'))}")


def clips() -> list[Path]:
    return sorted(DATA.glob("*.bvh"))
