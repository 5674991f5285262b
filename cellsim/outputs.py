"""Output files that never destroy what was there: staged beside their targets, renamed into place together.

Every file cellsim writes goes through :func:`staged` (or :func:`write_text` / :class:`VideoWriter` on top
of it). Outside a transaction a staged file is renamed onto its target as soon as it is complete. Inside
:func:`transaction` (the CLI opens one around every command) nothing is renamed until the whole command has
succeeded: a run that fails at its last step (the trace, a full disk) leaves every old report, trace, video
and plot exactly as it was, and removes its temporary files.

Targets are checked before any work starts (:func:`check_target`):

* a path that exists and is not a regular file (a directory, a FIFO, a device node, a socket) is refused;
* a symlink is **written through**: the file it points at is replaced and the link itself stays a link (a
  dangling link creates the file it names);
* a folder that cannot be created or written is refused, naming the flag.

Disk-full and permission errors while writing become :class:`~cellsim.errors.OutputError` naming the file.
"""
from __future__ import annotations

import contextlib
import contextvars
import errno
import os
import stat
import sys
import tempfile
from pathlib import Path

from .errors import OutputError

_PENDING: contextvars.ContextVar[list | None] = contextvars.ContextVar("cellsim_outputs", default=None)


def check_target(path: str | Path, what: str = "output") -> Path:
    """The real file ``path`` will write (symlinks followed), or OutputError if it cannot be written."""
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise OutputError(f"{what} {str(path)!r}: not a file name")
    real = Path(os.path.realpath(p))
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    except OSError as e:
        raise OutputError(f"{what} {path}: {e.strerror}") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise OutputError(f"{what} {path}: is {kind}; give a file path (cellsim replaces only regular files)")
    parent = real.parent
    probe = parent
    while not probe.exists():          # the folder is created on write: its nearest existing ancestor decides
        probe = probe.parent
    if not probe.is_dir():
        raise OutputError(f"{what} {path}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {path}: {probe} is not writable")
    return real


def _os_error(path, e: OSError) -> OutputError:
    if e.errno == errno.ENOSPC:
        why = "no space left on the device"
    elif e.errno == errno.EDQUOT:
        why = "disk quota exceeded"
    elif e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        why = f"permission denied ({e.strerror})"
    else:
        why = e.strerror or str(e)
    return OutputError(f"{path}: could not be written: {why}; any file already there is unchanged")


@contextlib.contextmanager
def staged(path: str | Path, suffix: str | None = None, *, now: bool = False):
    """A temporary path beside ``path``'s real file (same extension unless ``suffix``, so writers that go by
    it pick the same format). When the block succeeds the file is renamed onto the target, or, inside a
    :func:`transaction`, when the transaction commits (``now``: at once even inside one, for files that are
    themselves a saved state, read back by the same command: a study's description, a trained detector);
    when it fails the temporary file is removed."""
    real = check_target(path)
    try:
        real.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=real.parent, prefix=f".{real.stem}.",
                                   suffix=suffix or real.suffix or ".tmp")
        os.close(fd)
    except OSError as e:
        raise _os_error(path, e) from None
    pending = None if now else _PENDING.get()
    if pending is not None:
        pending["cleanup"].append(lambda: _unlink(tmp))   # if the transaction fails, even mid-block
    try:
        yield tmp
        os.chmod(tmp, 0o644)
    except OSError as e:
        _unlink(tmp)
        raise _os_error(path, e) from None
    except BaseException:
        _unlink(tmp)
        raise
    if pending is None:
        _rename(tmp, real, path)
    else:
        pending["commit"].append((tmp, real, path))


def _unlink(tmp: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


def _rename(tmp: str, real: Path, shown) -> None:
    try:
        os.replace(tmp, real)
    except OSError as e:
        _unlink(tmp)
        raise _os_error(shown, e) from None


def write_text(path: str | Path, text: str, *, now: bool = False) -> None:
    """``text`` into ``path``, staged (a failure never leaves half a file or loses the old one)."""
    with staged(path, ".tmp", now=now) as tmp:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def save_figure(fig, path: str | Path, dpi: int = 110) -> None:
    """A matplotlib figure as a PNG, staged like every output."""
    with staged(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")


def announce(message: str) -> None:
    """Tell the user a file was written (``report: r.json``): at once, or inside a transaction when it
    commits, so a failed command never claims an output it did not leave."""
    pending = _PENDING.get()
    if pending is None:
        print(message, file=sys.stderr)
    else:
        pending["announce"].append(message)


@contextlib.contextmanager
def transaction():
    """Hold every staged file until the block succeeds, then rename them all into place; on any failure
    (an exception, Ctrl-C) remove them, so the targets keep their old contents. Nested blocks join the
    outer one."""
    if _PENDING.get() is not None:
        yield
        return
    pending: dict = {"commit": [], "cleanup": [], "announce": []}
    token = _PENDING.set(pending)
    try:
        yield
    except BaseException:
        for undo in reversed(pending["cleanup"]):
            undo()
        raise
    finally:
        _PENDING.reset(token)
    commit = pending["commit"]
    for i, (tmp, real, shown) in enumerate(commit):
        try:
            _rename(tmp, real, shown)
        except OutputError:
            for t, _, _ in commit[i + 1:]:
                _unlink(t)
            raise
    for message in pending["announce"]:
        print(message, file=sys.stderr)


class VideoWriter:
    """An H.264 MP4 (VP9 for ``.webm``) that browsers play, written frame by frame through the FFmpeg binary
    of the ``imageio-ffmpeg`` wheel (OpenCV's wheel has no H.264 encoder): frames stream to the encoder as
    they are made, never held in memory. Staged like every output; frames RGB uint8, all one size."""

    def __init__(self, path: str | Path, fps: float):
        self.path, self.fps = path, fps
        check_target(path, "video")
        self._cm = self._writer = None
        self.frames = 0

    def write(self, frame) -> None:
        import numpy as np
        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        if self._writer is None:
            self._open(frame.shape[1], frame.shape[0])
        try:
            self._writer.send(frame)
        except (OSError, RuntimeError) as e:
            self.abort()
            raise OutputError(f"{self.path}: the video could not be written: {e}") from None
        self.frames += 1

    def _open(self, w: int, h: int) -> None:
        import imageio_ffmpeg
        if str(self.path).lower().endswith(".webm"):
            codec, extra = "libvpx-vp9", ["-deadline", "realtime", "-cpu-used", "8", "-b:v", "0", "-crf", "32"]
        else:
            codec, extra = "libx264", ["-preset", "veryfast", "-crf", "20", "-movflags", "+faststart"]
        pending = _PENDING.get()
        if pending is not None:     # a failed transaction stops the encoder before removing its file
            pending["cleanup"].append(self.abort)
        self._cm = staged(self.path)
        tmp = self._cm.__enter__()
        self._writer = imageio_ffmpeg.write_frames(tmp, (w, h), fps=self.fps, codec=codec, pix_fmt_out="yuv420p",
                                                   quality=None, macro_block_size=2, output_params=extra,
                                                   ffmpeg_log_level="error")
        self._writer.send(None)

    def close(self) -> None:
        """Finish the file (staged: renamed into place now, or when the transaction commits)."""
        if self._writer is None:
            raise OutputError(f"{self.path}: no frames to write")
        try:
            self._writer.close()
        except (OSError, RuntimeError) as e:
            self.abort()
            raise OutputError(f"{self.path}: the video could not be written: {e}") from None
        cm, self._cm, self._writer = self._cm, None, None
        cm.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the partial file; the target keeps what it had."""
        if self._cm is not None:
            with contextlib.suppress(Exception):
                self._writer.close()     # ffmpeg ends (it rewrites the file at the end for +faststart)
            cm, self._cm, self._writer = self._cm, None, None
            with contextlib.suppress(BaseException):
                cm.__exit__(OutputError, OutputError("aborted"), None)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False
