"""Where a command may write its output folder (``--out``), and the lock a writer holds on it.

The rule (:func:`check_output`), applied by ``gsg run``, ``gsg update`` and ``gsg synth`` before
any work: an output may be

- a missing path (it is created, with its missing parents),
- an empty folder,
- a folder gsg wrote itself of the same kind, which is then replaced atomically: a gsg map for
  ``run``/``update`` (gsg_core.io.store.map_dir_problem), a folder ``gsg synth`` wrote for
  ``synth`` (its inventory gsg_core.io.atomic.INVENTORY says kind :data:`SEQUENCE_KIND`), in both
  cases holding nothing gsg did not write.

Everything else is refused with ConfigError naming the path and why: a non-empty folder of
anything else, a file, a path whose first existing parent is a file, the current folder or one
that contains it, a path that is, contains or lies inside an input of the command (the source's
``source.path`` and other path options; an input map may be the output itself, not nest with it),
a name too long for gsg's sibling names (``.NAME.new.XXXXXXXX``), and a dangling symlink. A
symlink to an allowed folder is followed.

A writer holds :func:`output_lock` on its output for the whole command, so a second writer of the
same folder stops at once (ConfigError, exit 2) naming the holder.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import json
import logging
import os
import socket
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

from gsg_core.errors import ConfigError
from gsg_core.io.atomic import NAME_OVERHEAD, Vet, inventory_problem, real_target, recover_dir

log = logging.getLogger("gsg.outputs")

SEQUENCE_KIND = "gsg-synth"
"""Inventory kind of a folder written by ``gsg synth`` (a Replica-layout sequence)."""

OutputKind = Literal["map", "synth"]


def _vet(kind: OutputKind) -> Vet:
    if kind == "map":
        from gsg_core.io.store import map_dir_problem

        return map_dir_problem
    if kind == "synth":
        return lambda p: inventory_problem(p, SEQUENCE_KIND)
    raise ValueError(f"unknown output kind {kind!r}")


def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (as a name: links are not followed)."""
    while not os.path.lexists(path) and path.parent != path:
        path = path.parent
    return path


def _limit(path: Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(path, name))
    except (OSError, ValueError):
        return default


def _nesting(real: Path, other: Path) -> str | None:
    """How ``real`` relates to ``other``: "is", "lies inside", "contains" or None."""
    if real == other:
        return "is"
    if other in real.parents:
        return "lies inside"
    if real in other.parents:
        return "contains"
    return None


def output_problem(
    out: str | Path,
    *,
    kind: OutputKind = "map",
    sources: Iterable[tuple[str, str | Path]] = (),
    inputs: Iterable[tuple[str, str | Path]] = (),
) -> str | None:
    """None when a command may write its ``kind`` output to ``out``, else the reason (the rule of
    this module's docstring).

    ``sources``: (label, path) inputs the output must not be, contain or lie inside (label: a
    noun phrase for the message, e.g. ``"the source's source.path"``, see :func:`source_paths`);
    ``inputs``: (label, path) input maps that are read completely before the output is written,
    which the output may equal but not contain or lie inside.
    A crash between the two renames of an earlier save of ``out`` is repaired first.
    """
    if str(out) == "":
        return "the path is empty"
    given = Path(out)
    try:
        recover_dir(given)
    except OSError:
        pass  # the checks below report what is there
    real = real_target(given)
    base = _first_existing(real)
    limits_at = base if os.path.isdir(base) else base.parent
    name_max = _limit(limits_at, "PC_NAME_MAX", 255)
    for part in (real, *[p for p in real.parents if base in p.parents]):
        size = len(os.fsencode(part.name))
        room = name_max - NAME_OVERHEAD if part == real else name_max
        if size > room:
            return (f"the name {part.name[:40]!r}... is {size} bytes; this filesystem allows "
                    f"{room} here (gsg writes .NAME.new.XXXXXXXX beside it)")  # fmt: skip
    path_max = _limit(limits_at, "PC_PATH_MAX", 4096)
    if len(os.fsencode(str(real))) + NAME_OVERHEAD >= path_max:
        return f"the path is longer than this filesystem allows ({path_max} bytes)"
    if os.path.islink(given) and not os.path.lexists(real):
        return f"it is a symlink to {real}, which does not exist"
    cwd = real_target(os.getcwd())
    if real == cwd:
        return "it is the current folder"
    if real in cwd.parents:
        return f"it contains the current folder ({cwd})"
    for label, path in sources:
        how = _nesting(real, real_target(path))
        if how is not None:
            return f"it {how} {label} ({path})"
    for label, path in inputs:
        how = _nesting(real, real_target(path))
        if how not in (None, "is"):
            return f"it {how} {label} ({path})"
    if base != real:
        if not base.is_dir():
            return f"its parent {base} is a file, not a folder"
        if not os.access(base, os.W_OK | os.X_OK):
            return f"cannot create anything in {base} (no write permission)"
        return None
    if not real.is_dir():
        return "it is a file, not a folder"
    if not os.access(real.parent, os.W_OK | os.X_OK):
        return f"cannot replace anything in {real.parent} (no write permission)"
    if not any(real.iterdir()):
        return None
    why = _vet(kind)(real)
    if why is None:
        return None
    what = "a gsg map" if kind == "map" else "a folder written by gsg synth"
    return f"it is not empty and not {what} that gsg may replace ({why}); choose a new or empty folder"


def check_output(
    out: str | Path,
    *,
    flag: str = "--out",
    kind: OutputKind = "map",
    sources: Iterable[tuple[str, str | Path]] = (),
    inputs: Iterable[tuple[str, str | Path]] = (),
) -> Path:
    """Refuse, with ConfigError naming ``flag``, the path and why, an output the rule does not
    allow (:func:`output_problem`); returns ``Path(out)``."""
    why = output_problem(out, kind=kind, sources=sources, inputs=inputs)
    if why is not None:
        raise ConfigError(f"{flag} {out}: refusing to write there: {why}")
    return Path(out)


def source_paths(config: Any) -> list[tuple[str, Path]]:
    """(``"the source's source.KEY"``, path) for every path option of a RunConfig's source
    section: the ``sources`` of :func:`check_output`."""
    opts = config.source.options
    if not dataclasses.is_dataclass(opts):
        return []
    found = []
    for f in dataclasses.fields(opts):
        value = getattr(opts, f.name)
        if isinstance(value, Path):
            found.append((f"the source's source.{f.name}", value))
    return found


# ---------------------------------------------------------------------------------------------
# the writer's lock


def lock_path(out: str | Path) -> Path:
    """``.NAME.lock`` beside the folder a write to ``out`` lands on (symlinks followed)."""
    real = real_target(out)
    return real.parent / f".{real.name}.lock"


def _holder_text(holder: dict[str, Any]) -> str:
    if not holder:
        return "holder unknown"
    return (f"pid {holder.get('pid', '?')} on host {holder.get('host', '?')}, "
            f"since {holder.get('started', '?')}")  # fmt: skip


def _read_holder(fd: int) -> dict[str, Any]:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = json.loads(os.read(fd, 65536).decode("utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _pid_alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _take(path: Path, out: str | Path) -> int:
    """Open and lock ``path``; the fd of the lock file, which then names this process."""
    host = socket.gethostname()
    for _ in range(20):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise ConfigError(f"{out}: cannot create its lock file {path}: {exc.strerror}") from None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                flocked = True
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    flocked = False  # no flock on this filesystem: the pid below decides
                else:
                    raise ConfigError(
                        f"{out}: another gsg is writing it ({_holder_text(_read_holder(fd))}; "
                        f"lock file {path}); wait for it to finish or choose another output"
                    ) from None
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the previous holder removed the file between our open and flock
                os.close(fd)
                continue
            prev = _read_holder(fd)
            here = prev.get("host") == host
            if prev and (not here or (not flocked and _pid_alive(prev.get("pid")))):
                raise ConfigError(
                    f"{out}: another gsg may be writing it ({_holder_text(prev)}; lock file "
                    f"{path}); if that run has ended, remove the lock file"
                )
            if prev:
                log.info("%s: taking over the lock of pid %s, which is no longer running", out,
                         prev.get("pid"))  # fmt: skip
            me = {"pid": os.getpid(), "host": host,
                  "started": datetime.now(timezone.utc).isoformat(timespec="seconds")}  # fmt: skip
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, json.dumps(me).encode("utf-8"))
            os.fsync(fd)
            return fd
        except BaseException:
            os.close(fd)
            raise
    raise ConfigError(f"{out}: could not take the lock file {path} (it keeps being replaced)")


@contextmanager
def output_lock(out: str | Path) -> Iterator[Path]:
    """Hold the writer's lock of the output folder ``out`` for the block; yields the lock file.

    The lock is the file ``.NAME.lock`` beside the real output folder (:func:`lock_path`; missing
    parents are created), held with ``fcntl.flock`` and holding ``{"pid", "host", "started"}``.
    While one writer holds it, a second fails at once with ConfigError naming the holder. A lock
    file left by a writer of this host that died is no longer locked and is taken over; one left
    by another host is refused (the message says to remove it if that run has ended). Where the
    filesystem has no flock, the recorded pid decides. The file is removed at the end.
    """
    path = lock_path(out)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create its folder {path.parent}: {exc.strerror}") from None
    fd = _take(path, out)
    try:
        yield path
    finally:
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                path.unlink()
        except OSError:
            pass
        os.close(fd)
