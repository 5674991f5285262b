"""Caches are keyed by the code that builds them, and the suite never reads the user's cache."""
import os
from pathlib import Path

import pytest

from cellsim import paths


def test_the_suite_has_a_cache_folder_of_its_own():
    user = Path.home() / ".cache" / "cellsim"
    here = paths.cache_dir().resolve()
    assert here != user.resolve() and "CELLSIM_CACHE" in os.environ
    assert not os.environ.get("CELLSIM_TEST_CACHE") or Path(os.environ["CELLSIM_TEST_CACHE"]).resolve() == here


def test_a_code_key_follows_every_byte_of_its_sources(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    k = paths.code_key(a, b)
    assert paths.code_key(a, b) == k and paths.code_key(b, a) != k
    a.write_text("x = 1 \n")
    assert paths.code_key(a, b) != k
    assert paths.code_key("kernel:stream") != paths.code_key("kernel:haar")


@pytest.mark.parametrize("build, modules", [
    ("face clip", ["apps/face/clip.py", "apps/face/model.py", "apps/face/render.py"]),
    ("hair views", ["apps/face/hair.py", "apps/face/model.py", "apps/face/render.py"]),
    ("body", ["apps/mocap/body.py"]),
])
def test_each_cache_is_keyed_by_the_code_that_builds_it(build, modules, monkeypatch, tmp_path):
    """Each builder's key names its own sources: an edit to any of them builds the cache afresh."""
    seen = []
    real = paths.code_key

    def spy(*sources):
        seen.extend(str(s) for s in sources)
        return real(*sources)
    monkeypatch.setattr(paths, "code_key", spy)
    monkeypatch.setenv("CELLSIM_CACHE", str(tmp_path))
    if build == "face clip":
        from cellsim.apps.face.clip import clip_key
        from cellsim.apps.face.render import Camera
        clip_key("round", 4, Camera())
    elif build == "hair views":
        from cellsim.apps.face import hair

        class Keyed(Exception):
            pass

        def stop(*a, **k):             # the key is made; rendering the views is not this test's business
            raise Keyed
        monkeypatch.setattr(hair, "render_view", stop)
        with pytest.raises(Keyed):
            hair.database("short", progress=False)
    else:
        from cellsim.apps.mocap.body import load_body
        load_body("M170-92")
    for m in modules:
        assert any(s.replace("\\\\", "/").endswith(m.split("/", 1)[1]) for s in seen), (m, seen)


def test_the_mocap_caches_name_their_code_and_kernels(monkeypatch):
    import inspect

    from cellsim.apps.mocap import dictionary, tree
    assert "code_key(" in inspect.getsource(dictionary._key) and '"kernel:render"' in inspect.getsource(dictionary._key)
    assert "code_key(" in inspect.getsource(tree._key) and '"kernel:treedist"' in inspect.getsource(tree._key)


def test_two_builders_of_one_cached_file_at_once_both_finish(tmp_path):
    """Two writers of the same cached file, both mid-write at once (threads here; processes alike), each
    finish, the file holds one whole version and no temporary is left. With one shared temporary name the
    first rename took the second writer's file away (the suite's parallel recount failed so in CI)."""
    import threading
    target = tmp_path / "built.npy"
    both_writing = threading.Barrier(2)
    errors = []

    def build(value):
        try:
            with paths.cache_file(target) as tmp:
                assert tmp.suffix == ".npy" and tmp.parent == tmp_path and tmp != target
                import numpy as np
                np.save(tmp, np.full(1000, value))
                both_writing.wait(timeout=10)
        except Exception as e:          # noqa: BLE001 - reported below, from the main thread
            errors.append(e)
    threads = [threading.Thread(target=build, args=(v,)) for v in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    import numpy as np
    got = np.load(target)
    assert len(set(got.tolist())) == 1 and got[0] in (1, 2)
    assert [p.name for p in tmp_path.iterdir()] == ["built.npy"]


def test_a_failed_build_leaves_no_cached_file(tmp_path):
    target = tmp_path / "built.npz"
    with pytest.raises(RuntimeError), paths.cache_file(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("the build failed")
    assert list(tmp_path.iterdir()) == []


def test_threads_that_need_the_counting_plugin_at_once_all_get_it(tmp_path, monkeypatch):
    from concurrent.futures import ThreadPoolExecutor

    from cellsim.cost import counter
    if counter.missing():
        pytest.skip("the instruction counter's tools are not installed")
    monkeypatch.setenv("CELLSIM_CACHE", str(tmp_path))
    with ThreadPoolExecutor(max_workers=3) as pool:
        libs = list(pool.map(lambda _: counter.plugin_path(), range(3)))
    assert len(set(libs)) == 1 and libs[0].stat().st_size > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [libs[0].name]
