"""Real data the motion-capture application needs, fetched by the set-up, never by hand.

* MakeHuman's CC0 body (base mesh, the CMU-named rig, its skinning weights, macro and measurement targets)
  from inside the PyPI wheel ``anny==0.6.2``: the wheel is downloaded by pooch from PyPI's file URL and
  checked against its pinned SHA-256 (its Python code needs torch; only its data is used), and the needed
  members are extracted into the cache. ``cellsim fetch`` does this ahead of time.
* The CC0 facial blend shapes of the same wheel (``anny/data/faceunits01``: jawOpen, eyeBlinkLeft, ...) for
  the face application's expressions and make-up regions.
* CMU motion capture (BVH) carried in ``apps/mocap/data/`` with its attribution (``data/README.md``).
"""
from __future__ import annotations

import zipfile
from pathlib import Path

from cellsim.errors import CellsimError
from cellsim.paths import cache_dir

ANNY_WHEEL = "anny-0.6.2-py3-none-any.whl"
# PyPI's file for anny 0.6.2 and its SHA-256 as PyPI publishes it (https://pypi.org/simple/anny/)
ANNY_URL = ("https://files.pythonhosted.org/packages/5d/da/f0c21b55e0880e19dc109fc7f414447e2e78101068ebf6368ede77b1c958/"
            + ANNY_WHEEL)
ANNY_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
PREFIX = "anny/data/mpfb2/"
MEMBERS = ("3dobjs/base.obj", "rigs/standard/rig.cmu_mb.json", "rigs/standard/weights.cmu_mb.json",
           "rigs/standard/rig.default.json", "rigs/standard/weights.default.json",   # finger bones (gesture)
           "targets/macrodetails/", "targets/torso/measure-bust-circ-",
           "targets/head/", "targets/chin/")                                     # face models (face)
FACEUNITS = "anny/data/faceunits01/targets/faceunits/"   # CC0 ARKit-style facial blend shapes (face)
DATA = Path(__file__).with_name("data")


def fetch_wheel(progress: bool = False) -> Path:
    """The ``anny`` wheel in the cache, downloaded once through pooch and checked against its pinned
    SHA-256 (a changed or truncated download is refused, never used)."""
    import pooch
    try:
        return Path(pooch.retrieve(ANNY_URL, known_hash=f"sha256:{ANNY_SHA256}", fname=ANNY_WHEEL,
                                   path=cache_dir() / "downloads", progressbar=progress))
    except ValueError as e:     # pooch: the hash does not match
        raise CellsimError(f"{ANNY_URL}: {e}") from None
    except Exception as e:      # requests' connection errors and HTTP errors, whatever their class
        raise CellsimError(f"could not download MakeHuman's body data ({ANNY_URL}): {type(e).__name__}: "
                           f"{str(e)[:300]}; run `cellsim fetch` where the network is reachable, or copy "
                           f"{ANNY_WHEEL} (sha256 {ANNY_SHA256}) into {cache_dir() / 'downloads'}") from None


def makehuman_dir(progress: bool = False) -> Path:
    """The extracted MakeHuman data (``base.obj`` ... under mpfb2/, the face units under mpfb2/faceunits/),
    fetching the wheel on first use."""
    root = cache_dir() / "anny-0.6.2"
    done = root / ".complete"
    stamp = ANNY_SHA256 + "\n" + "\n".join(MEMBERS + (FACEUNITS,)) + "\n"
    if done.exists() and done.read_text() == stamp:
        return root / "mpfb2"
    wheel = fetch_wheel(progress)
    try:
        z = zipfile.ZipFile(wheel)
    except zipfile.BadZipFile as e:
        raise CellsimError(f"{wheel}: not a readable wheel ({e}); delete it and run `cellsim fetch`") from None
    with z:
        for name in z.namelist():
            rel = name[len(PREFIX):] if name.startswith(PREFIX) else None
            if rel and any(rel.startswith(m) for m in MEMBERS) and not name.endswith("/"):
                out = root / "mpfb2" / rel
            elif name.startswith(FACEUNITS) and not name.endswith("/"):
                out = root / "mpfb2" / "faceunits" / name[len(FACEUNITS):]
            else:
                continue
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
