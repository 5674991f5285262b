"""The face frame's two host stages, and the second one in a worker process.

A frame is tracked (``Tracker.step``: the matcher graph, the pose fit, visibility, re-seeding), then
rendered (``render_frame``: the make-up graph, the hair's blend and composite graphs). Frame k's render
needs only frame k's tracked pose; frame k + 1's tracking needs nothing of frame k's render. So the two
stages can overlap on two host cores, as a pipeline one frame deep: while the tracker works on frame
k + 1, a worker process renders frame k. Python holds one core at a time per process (the plans are
built in Python), and a single process kept this 2-core host about 1.06 cores busy (docs/FACE.md "Host
speed"); a thread would share the interpreter's lock, so the render stage runs in its own process.
The render's set-up that needs only the pose (``prepare``: the posed vertices, the make-up's tiles laid out
for its tasks, the hair's placement and footprint) is made in the tracker's process (``Worker.ready``)
right after the tracking, while the worker still renders the frame before: made after collecting that
frame, it would leave the worker idle for as long as it takes.

``Inline`` renders in the caller, one stage after the other: the same results, the serial baseline.
``Worker`` renders in a second process with its own PoCL device. Both give the same pixels and the same
graphs (``tests/test_face.py``), and the graphs the machines time are the ones the render ran.

The protocol is ``submit(job)`` then ``result()``, with one job in flight or two (``Worker``'s
``depth``): the frame loop (``frames``) submits frame k's render, tracks frame k + 1, then collects frame
k (with two, frame k - 1). ``graphs()`` then gives the graphs the collected frame's render ran (built,
and pickled across, only when asked for: the app times them, the benchmark does not). The app runs two
in flight by default, in runs of frames it times on the models after each run (``app.CHUNK``).
"""
from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, replace

import numpy as np

from cellsim.errors import CellsimError

from . import hair as hairmod
from .makeup import apply_makeup_tiles, from_tiles, makeup_graph, makeup_plan, rgb_to_tiles
from .render import Camera, to_camera
from .track import EXPR


@dataclass
class Job:
    """One frame to render: the camera's frame and the tracked pose and expression."""
    k: int
    frame: np.ndarray        # [H, W, 3] uint8
    R: np.ndarray
    t: np.ndarray
    expr: np.ndarray
    prep: dict | None = None  # the render's set-up made ahead in the tracker's process (``prepare``)
    slot: int = 0            # which of the shared frame slots holds its frame and gets its result (``Worker``)


@dataclass
class Rendered:
    rgba: np.ndarray         # [H, W, 4] uint8: the result
    views: list | None       # the hair's four database views, their weights and its placement (None: no hair)
    weights: np.ndarray | None
    A: np.ndarray | None
    P: np.ndarray            # the posed model's camera-space vertices the make-up used


def prepare(machine, job: Job, model, cam: Camera, tex, db) -> Job:
    """``job`` with the render's set-up that needs only its pose: the posed vertices, the make-up's
    drawn triangles and tiles laid out for the make-up graph's tasks (``makeup_plan``), and the hair's
    placement and the frame tiles it lands in (``hair_footprint``). ``Worker`` makes it in the tracker's
    process, which would otherwise wait for the render (the longer stage) each frame; the render then
    builds its graphs from it, the same graphs as from the pose alone."""
    P = to_camera(model.shape(dict(zip(EXPR, job.expr))), job.R, job.t)
    prep = {"P": P}
    if tex is not None:
        prep["makeup"] = makeup_plan(machine, P, model, cam, tex)
    if db is not None:
        place = prep["place"] = hairmod.hair_place(job.R, job.t, cam)
        prep["footprint"] = hairmod.hair_footprint(db, place.views, place.A, cam)
    return replace(job, prep=prep)


def render_frame(machine, job: Job, model, cam: Camera, tex, db, device, variant: str,
                 arena=None, tiles: np.ndarray | None = None, into: np.ndarray | None = None) -> tuple[Rendered, dict]:
    """Make-up and hair on ``job``'s frame at its pose, through the task graphs on PoCL: the result and the
    graphs that ran (``makeup``, ``hair``). The frame stays tile-major from the
    camera's frame to the hair's composite. What ``job.prep`` holds (``prepare``) is used, not made again.
    ``arena``: the hair's ``runtime.Arena``, kept by a stage between its frames, so that the database views
    a frame shares with the frame before are not copied again (the result is copied out of it).
    ``tiles``: the frame already in the tile-major layout (``rgb_to_tiles``), when the caller made it;
    ``into``: where to write the result (H x W x 4 uint8)."""
    if job.prep is None:
        job = prepare(machine, job, model, cam, tex, db)
    prep = job.prep
    P = prep["P"]
    built: dict = {}
    out = rgb_to_tiles(job.frame) if tiles is None else tiles
    if tex is not None:
        out, built["makeup"] = apply_makeup_tiles(machine, out, P, model, cam, tex, device, variant,
                                                  plan=prep["makeup"])
    place = (None, None, None)
    if db is not None:
        place = prep["place"]
        out, built["hair"] = hairmod.apply_hair_tiles(
            machine, out, db, job.R, job.t, cam, device, variant, place=place, footprint=prep["footprint"],
            arena=arena)
    return Rendered(from_tiles(out, cam.width, cam.height, into), *place, P), built


def render_graphs(machine, job: Job, model, cam: Camera, tex, db) -> dict:
    """The graphs ``render_frame`` runs for ``job`` (``makeup``, ``hair``), built again from its set-up
    (``job.prep``, made by ``prepare``) without the frame's pixels or the hair's views: what the models
    time. The app builds them here, after a frame is collected, instead of having the render worker send
    its own (pickling them cost the worker about 4 ms a frame, and this process as much to read them,
    inside the frame loop); they are the graphs that ran (tests/test_face.py)."""
    if job.prep is None:
        job = prepare(machine, job, model, cam, tex, db)
    prep, built = job.prep, {}
    if tex is not None:
        built["makeup"] = makeup_graph(machine, None, prep["P"], model, cam, tex, plan=prep["makeup"])[0]
    if db is not None:
        place = prep["place"]
        built["hair"] = hairmod.hair_graph(machine, None, None, place.views, place.weights, place.A, cam,
                                           footprint=prep["footprint"])[0]
    return built


class _Stage:
    """What both render stages share: a context manager that closes the stage, ``ready(job)``, the job
    with whatever set-up this stage makes before it is submitted (none here), and ``depth``, the frames
    ``frames`` keeps in flight (one here)."""

    depth = 1

    def ready(self, job: Job) -> Job:
        return job

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Inline(_Stage):
    """The render stage in the caller's process: ``result()`` renders the submitted job."""

    def __init__(self, machine, model, cam: Camera, tex, db, device, variant: str):
        from collections import deque

        from cellsim.runtime import Arena
        self._args = (model, cam, tex, db, device, variant, Arena())
        self._machine = machine
        self._jobs: deque = deque()
        self._built = None

    def submit(self, job: Job) -> None:
        self._jobs.append(job)

    def result(self) -> Rendered:
        r, self._built = render_frame(self._machine, self._jobs.popleft(), *self._args)
        return r

    def graphs(self) -> dict:
        return self._built


class _Frames:
    """The two frames that cross between the processes each frame, in shared memory: the camera's frame
    in, already in the tile-major RGBA layout the render starts from (``rgb_to_tiles``, made by the
    tracker's process, which has the lighter stage), and the result (H x W x 4) out, written there by the
    render's last step. Pickled through the socket they cost the two processes about 4 ms of CPU a frame
    together; here a frame is written once each way and copied out once. ``slots`` of each,
    one per job that can be in flight (``Worker``'s ``depth``): the parent writes frame k's into slot
    k mod ``slots`` only after collecting frame k - ``slots``, whose slot it was."""

    def __init__(self, cam: Camera, names: tuple[str, ...] | None = None, slots: int = 1):
        from multiprocessing import shared_memory
        if names is not None:
            slots = len(names) // 2
        shapes = [(cam.height * cam.width * 4,)] * slots + [(cam.height, cam.width, 4)] * slots
        if names is None:           # the parent makes them
            self.shm = [shared_memory.SharedMemory(create=True, size=int(np.prod(q))) for q in shapes]
        else:                       # the worker attaches; the parent alone removes them
            from multiprocessing import resource_tracker
            self.shm = [shared_memory.SharedMemory(name=n) for n in names]
            for m in self.shm:
                resource_tracker.unregister(m._name, "shared_memory")
        arrays = [np.ndarray(q, np.uint8, buffer=m.buf) for q, m in zip(shapes, self.shm)]
        self.frame, self.result = arrays[:slots], arrays[slots:]     # a list of each, by slot
        self.owner = names is None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.shm)

    def close(self) -> None:
        self.frame = self.result = None
        for m in self.shm:
            m.close()
            if self.owner:
                m.unlink()


def _shipped(db):
    """The hair database as it goes to the worker: a mapped cache file by its name (the worker maps it too,
    and the two share the pages), anything else as itself."""
    if isinstance(db, np.memmap) and db.filename and db.mode == "r":
        return ("mapped", db.filename)
    return db


def _unshipped(db):
    if isinstance(db, tuple) and db and db[0] == "mapped":
        return np.load(db[1], mmap_mode="r")
    return db


def _serve(conn) -> None:
    """The worker's loop: its set-up first, then render each job, send the result, then (when asked) the
    graphs it ran, without their regions' data (the models time the plans). A job without its frame finds
    it in the shared frames, and its result goes back there."""
    from cellsim.runtime import Arena, get_device
    machine, model, cam, tex, db, variant, send_graphs, names = conn.recv()
    arena = Arena()                 # the hair's main memory, kept from frame to frame
    try:
        db = _unshipped(db)
        device = get_device()
        shared = _Frames(cam, names) if names else None
    except Exception as e:          # noqa: BLE001: the parent reports it
        conn.send(("error", -1, f"{type(e).__name__}: {e}", isinstance(e, CellsimError)))
        return
    conn.send(("ready",))
    # jobs are read by a thread of their own: with two frames in flight the parent sends the next job
    # while this loop sends a result and its graphs, and two processes each sending a message larger than
    # the socket's buffer, neither reading, would wait for each other for ever
    import queue
    import threading
    jobs: queue.Queue = queue.Queue()

    def read() -> None:
        while True:
            try:
                job = conn.recv()
            except (EOFError, OSError):  # the parent is gone
                job = None
            jobs.put(job)
            if job is None:
                return
    threading.Thread(target=read, daemon=True).start()
    while True:
        job = jobs.get()
        if job is None:
            return
        try:
            inshm = job.frame is None           # its frame, tile-major, in the shared slot; the result to go there
            r, built = render_frame(machine, job, model, cam, tex, db, device, variant, arena,
                                    tiles=shared.frame[job.slot] if inshm else None,
                                    into=shared.result[job.slot] if inshm else None)
        except Exception as e:      # noqa: BLE001
            msg = str(e) if isinstance(e, CellsimError) else f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
            conn.send(("error", job.k, msg, isinstance(e, CellsimError)))
            continue
        if inshm:
            r.rgba = None
        try:
            conn.send(("done", r))
            if send_graphs:         # to be timed: without the frame and hair views they were run on (10 MB)
                for g in built.values():
                    g.memory.forget_data()
                conn.send(("graphs", built))
        except OSError:             # the parent stopped collecting (a frame before this one failed) and left
            return


class Worker(_Stage):
    """The render stage in a second process: a fresh interpreter (``python -m cellsim.apps.face.stages``,
    so the caller's main module is never imported again, as multiprocessing's spawn would) with its own
    PoCL device, talking over a local socket. ``graphs``: whether the graphs each frame ran come back
    (pickling them costs the worker about 4 ms a frame, after the frame's result is sent, and the
    receiver as much; the app sends none and builds them again when it times a frame:
    ``render_graphs``). ``depth``: how many frames may be in flight, submitted and not yet collected (1, or 2: see
    ``frames``)."""

    def __init__(self, machine, model, cam: Camera, tex, db, variant: str, *, graphs: bool = True,
                 depth: int = 1):
        import os
        import subprocess
        import sys
        import tempfile
        from collections import deque
        from multiprocessing.connection import Listener
        if depth not in (1, 2):
            raise CellsimError(f"face: {depth} frames in flight; the render stage takes 1 or 2")
        self._dir = tempfile.mkdtemp(prefix="cellsim-face-")
        key = os.urandom(16)
        self._listener = Listener(os.path.join(self._dir, "render.sock"), "AF_UNIX", authkey=key)
        self._graphs, self._k, self._conn = graphs, None, None
        self.depth, self._pending = depth, deque()       # the frames submitted and not yet collected
        self._prep = (machine, model, cam, tex, db)      # what ``prepare`` needs, in this process
        try:
            self._shared = _Frames(cam, slots=depth)
        except OSError:                             # no shared memory here: the frames are pickled
            self._shared = None
        self._proc = subprocess.Popen([sys.executable, "-m", "cellsim.apps.face.stages", self._listener.address],
                                      stdin=subprocess.PIPE)
        self._proc.stdin.write(key)                 # the socket's key, never on the command line
        self._proc.stdin.close()
        try:
            self._conn = self._accept()
            self._conn.send((machine, model, cam, tex, _shipped(db), variant, graphs,
                             self._shared.names if self._shared is not None else None))
            self._recv("ready")
        except BaseException:
            self.close()
            raise

    def _accept(self):
        import threading
        box: list = []
        th = threading.Thread(target=lambda: box.append(self._listener.accept()), daemon=True)
        th.start()
        while th.is_alive():
            th.join(0.2)
            if self._proc.poll() is not None and th.is_alive():
                raise CellsimError(f"face: the render worker process ended while starting (exit code "
                                   f"{self._proc.returncode})")
        return box[0]

    def _recv(self, want: str):
        try:
            msg = self._conn.recv()
        except (EOFError, OSError):
            code = self._proc.wait(5)
            k = self._pending[0] if self._pending else self._k
            where = f" at frame {k}" if k is not None else " while starting"
            raise CellsimError(f"face: the render worker process ended{where} (exit code {code})") from None
        if msg[0] == "error":
            _, k, text, known = msg
            if known:
                raise CellsimError(text)
            raise CellsimError(f"face: the render worker failed {f'at frame {k}' if k >= 0 else 'while starting'}: "
                               f"{text}")
        assert msg[0] == want, (msg[0], want)
        return msg[1] if len(msg) > 1 else None

    def ready(self, job: Job) -> Job:
        """``job`` with its render's set-up (``prepare``), made in this process. ``frames`` calls it while
        the worker still renders the frame before, so the worker does not wait for it."""
        return prepare(self._prep[0], job, *self._prep[1:])

    def submit(self, job: Job) -> None:
        """Send ``job`` to the worker; at most ``depth`` frames are in flight (``result`` collects the
        oldest)."""
        if len(self._pending) >= self.depth:
            raise CellsimError(f"face: frame {job.k} submitted with {len(self._pending)} frames in flight "
                               f"(at most {self.depth}); collect one first")
        self._k = job.k
        if job.prep is None:
            job = self.ready(job)
        sh = self._shared
        slot = job.k % self.depth
        if sh is not None and job.frame.shape == sh.result[slot].shape[:2] + (3,) and job.frame.dtype == np.uint8:
            rgb_to_tiles(job.frame, out=sh.frame[slot])
            job = replace(job, frame=None, slot=slot)
        self._conn.send(job)
        self._pending.append(job.k)

    def result(self) -> Rendered:
        """The oldest submitted frame's render (the worker renders them in order). A frame whose render
        failed is collected too: the error names it."""
        try:
            r = self._recv("done")
        finally:
            k = self._pending.popleft() if self._pending else self._k
        if r.rgba is None:
            r.rgba = self._shared.result[k % self.depth].copy()
        return r

    def graphs(self) -> dict:
        return self._recv("graphs") if self._graphs else {}

    def close(self) -> None:
        import shutil
        import subprocess
        if self._conn is not None:
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._conn.close()
            self._conn = None
        try:
            self._proc.wait(10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(5)
        self._listener.close()
        if self._shared is not None:
            self._shared.close()
            self._shared = None
        shutil.rmtree(self._dir, ignore_errors=True)


class FrameError(CellsimError):
    """A frame's tracking or render failed: ``frame`` is which, the message says why. The frames before it
    were all yielded (``frames``)."""

    def __init__(self, frame: int, message: str):
        super().__init__(message)
        self.frame = frame


@dataclass
class Frame:
    """One frame through both stages (``frames``)."""
    res: object              # the tracker's FrameResult (None for frame 0: the located start)
    job: Job                 # the pose and expression it was rendered at
    points: np.ndarray       # the tracker's points on this frame (frame 0: the seeds)
    rendered: Rendered
    seconds: float | None    # the host's frame time: tracking frame k + 1, then collecting frame k (None for
                             # the clip's last frame, collected with nothing left to track)
    latency: float = 0.0     # from the start of this frame's tracking to its collection (seconds), what the
                             # consumer did in between included

    @property
    def k(self) -> int:
        return self.job.k


def frames(tracker, stage, clip, start: int = 0, stop: int | None = None):
    """Track and render ``clip`` in order (frames ``start`` to ``stop``, default all; ``tracker`` has
    tracked frame ``start`` - 1), the tracking of frame k + 1 overlapped with the render of frame
    k when ``stage`` is a ``Worker``. Yields each frame once rendered. With one frame in flight (the
    stage's ``depth``: 1 unless a ``Worker`` was given 2) nothing new is submitted until the consumer
    takes the next one, so what it does with a frame (timing it on the models, writing the video) overlaps
    with neither stage. With two, frame k is submitted while frame k - 1 is still queued or rendering, so
    the worker takes the next frame as soon as it has sent one, instead of waiting for this process
    (tracking and render times vary from frame to frame, and each stage's slow frames then wait for the
    other's); it renders on while the consumer works, so only a light consumer (the benchmark's) gives a
    frame time of the two stages alone. ``seconds``: from tracking frame k + ``depth`` to collecting frame
    k (one stage after the other with ``Inline``, so the sum of both), None for the frames collected after
    the last (``stop`` - 1) is tracked. Raises ``FrameError`` after yielding every frame before the one
    that failed."""
    from collections import deque
    st = tracker.st
    depth = stage.depth
    pending: deque = deque()            # (job, tracker result, points, tracking's start) in flight, oldest first
    stop = len(clip) if stop is None else stop
    for k in range(start, stop + 1):
        t1 = time.perf_counter()
        job = failed = None
        if k < stop:
            try:
                res = tracker.step(clip[k]) if k else None
                R, t, e = (res.R, res.t, res.expr) if k else (st.R, st.t, st.expr)
                job = Job(k, clip[k], R.copy(), t.copy(), np.array(e, float))
                pts = res.tracked if k else st.pos.copy()
            except CellsimError as err:
                failed = FrameError(k, str(err))
            if job is not None:
                try:                        # the render's set-up, while frame k - 1 is still rendered
                    job = stage.ready(job)
                except CellsimError as err:  # (``prepare`` refused this frame's pose)
                    job, failed = None, FrameError(k, str(err))
        # collect the oldest when the stage holds all it can, and every one when nothing more will come
        while pending and (len(pending) >= depth or job is None):
            pjob, pres, ppts, pt = pending.popleft()
            try:
                r = stage.result()
            except CellsimError as err:
                raise FrameError(pjob.k, str(err)) from None
            now = time.perf_counter()
            yield Frame(pres, pjob, ppts, r, now - t1 if job is not None else None, now - pt)
        if failed is not None:
            raise failed
        if job is None:
            return
        stage.submit(job)
        pending.append((job, res, pts, t1))


def renderer(host_procs: int, machine, model, cam: Camera, tex, db, device, variant: str, *, graphs: bool = True,
             depth: int = 1):
    """``Worker`` when ``host_procs`` is 2 (the tracker in this process, the render in a second one, with
    ``depth`` frames in flight), ``Inline`` when it is 1."""
    if host_procs not in (1, 2):
        raise CellsimError(f"face: --host-procs must be 1 or 2, not {host_procs}")
    if host_procs == 1:
        return Inline(machine, model, cam, tex, db, device, variant)
    return Worker(machine, model, cam, tex, db, variant, graphs=graphs, depth=depth)


if __name__ == "__main__":          # the render worker (``Worker``), its classes pickled under their module's name
    import sys
    from multiprocessing.connection import Client

    from cellsim.apps.face import stages
    stages._serve(Client(sys.argv[1], "AF_UNIX", authkey=sys.stdin.buffer.read()))
