"""Atomic file and directory writes: write beside, fsync, rename.

A directory output (a map, a synthetic sequence) is written by :func:`atomic_replace_dir`, which
only ever replaces a folder gsg wrote itself. It records what it wrote in ``DIR/.gsg-output.json``
(:data:`INVENTORY`: the output's kind and every entry under DIR) and replaces an existing folder
only when it is missing, empty, or holds exactly what such an inventory lists (or what the caller's
own recogniser accepts). Names gsg uses beside an output ``DIR`` in its parent:

    .DIR.new.XXXXXXXX   the folder being built (XXXXXXXX: 8 of [a-z0-9_]); a crash leaves it,
                        the next successful save of DIR removes it
    .DIR.old            the previous DIR during the swap; a crash between the two renames leaves
                        it, :func:`recover_dir` puts it back
    .DIR.lock           the writer's lock (gsg_core.io.outputs.output_lock)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from gsg_core import __version__
from gsg_core.errors import ConfigError, GsgError

INVENTORY = ".gsg-output.json"
"""File inside every folder atomic_replace_dir writes: ``{"kind", "gsg_version", "entries"}``,
``entries`` being every file and folder under it (POSIX relative paths, the inventory excepted)."""

TEMP_SUFFIX_CHARS = "abcdefghijklmnopqrstuvwxyz0123456789_"
"""The characters of tempfile.mkdtemp's 8-character random part."""

NAME_OVERHEAD = len(".") + len(".new.") + 8
"""Bytes the longest sibling name (``.DIR.new.XXXXXXXX``) adds to the name of DIR."""

Vet = Callable[[Path], "str | None"]
"""``vet(folder)``: None when an existing non-empty folder is gsg's own output of the expected
kind (so it may be replaced), else the reason it is not, for the error message."""


class OutputWriteError(GsgError, OSError):
    """Writing an output failed (disk full, permissions, I/O error); the message names the path and
    says what is left there. ``errno`` is the errno of the underlying OSError."""


def _umask_mode(mode: int = 0o666) -> int:
    """``mode`` filtered by the process umask (mkstemp creates files 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return mode & ~umask


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _umask_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_with(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` to produce the file beside ``path``, fsync it, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, _umask_mode())
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


# ---------------------------------------------------------------------------------------------
# directory outputs


def real_target(target: str | Path) -> Path:
    """The absolute path a write to ``target`` lands on: symlinks followed (a link to a map means
    the map it points to), ``..`` folded. A dangling link yields where it points."""
    return Path(os.path.realpath(target))


def old_path(target: Path) -> Path:
    """``.NAME.old`` beside ``target``: the previous folder during a swap."""
    return target.parent / f".{target.name}.old"


def temp_dirs(target: Path) -> list[Path]:
    """Folders ``.NAME.new.XXXXXXXX`` beside ``target`` (gsg's own build folders), sorted."""
    pat = re.compile(rf"\.{re.escape(target.name)}\.new\.[{TEMP_SUFFIX_CHARS}]{{8}}")
    try:
        names = os.listdir(target.parent)
    except OSError:
        return []
    found = [target.parent / n for n in names if pat.fullmatch(n)]
    return sorted(p for p in found if p.is_dir() and not p.is_symlink())


def _entries(folder: Path) -> list[str]:
    """Every file, folder and link under ``folder`` (links not followed), relative POSIX paths,
    sorted; the inventory itself left out."""
    out = []
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        out += [(rel / n).as_posix() for n in (*dirs, *files)]
    return sorted(e for e in out if e != INVENTORY)


def write_inventory(folder: Path, kind: str) -> None:
    """Record ``kind`` and every entry under ``folder`` in ``folder/INVENTORY``."""
    body = {"kind": kind, "gsg_version": __version__, "entries": _entries(folder)}
    (folder / INVENTORY).write_text(json.dumps(body, indent=0), encoding="utf-8")


def read_marker(folder: Path, name: str) -> tuple[dict | None, str | None]:
    """The JSON object in ``folder/name`` and None, or None and why it cannot be had (missing,
    unreadable, not an object), for the messages of the recognisers."""
    try:
        data = json.loads((folder / name).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None, f"it has no {name}"
    except (OSError, ValueError) as exc:
        return None, f"its {name} cannot be read ({exc})"
    if not isinstance(data, dict):
        return None, f"its {name} is not a JSON object"
    return data, None


def inventory_problem(folder: Path, kind: str) -> str | None:
    """None when ``folder`` holds an inventory of ``kind`` and nothing it does not list, else why
    not (names up to three entries gsg did not write)."""
    inv, why = read_marker(folder, INVENTORY)
    if inv is None:
        return why
    if inv.get("kind") != kind:
        return f"its {INVENTORY} says kind {inv.get('kind')!r}, not {kind!r}"
    listed = inv.get("entries")
    if not isinstance(listed, list):
        return f"its {INVENTORY} has no list of entries"
    return foreign_problem(set(_entries(folder)) - set(map(str, listed)))


def foreign_problem(foreign: set[str] | list[str]) -> str | None:
    """None for no ``foreign`` entries, else a reason naming up to three of them."""
    names = sorted(foreign)
    if not names:
        return None
    shown = ", ".join(repr(f) for f in names[:3])
    more = f" and {len(names) - 3} more" if len(names) > 3 else ""
    return f"it holds {shown}{more}, which gsg did not write"


def replace_problem(target: Path, vet: Vet) -> str | None:
    """None when ``target`` may be replaced (missing, an empty folder, or a folder ``vet``
    accepts), else the reason."""
    if not os.path.lexists(target):
        return None
    if target.is_symlink():
        return "it is a symlink to a path that does not exist"
    if not target.is_dir():
        return "it is a file, not a folder"
    if not any(target.iterdir()):
        return None
    return vet(target)


def atomic_replace_dir(
    target: str | Path,
    build: Callable[[Path], None],
    *,
    kind: str,
    vet: Vet | None = None,
    what: str = "output",
) -> Path:
    """Build a whole directory beside ``target`` and swap it in; returns ``target``.

    ``build(tmp_dir)`` fills a fresh sibling ``.NAME.new.XXXXXXXX``; then :data:`INVENTORY`
    (``kind`` + every entry) is written into it, every file is fsynced, the old folder is renamed
    to ``.NAME.old``, the new one renamed into place and the old one removed. A crash at any point
    leaves either the old complete folder at ``target`` or the new one (a leftover ``.NAME.old``
    is put back by :func:`recover_dir`). A symlink ``target`` is followed: the folder it points to
    is replaced, the link stays.

    Only gsg's own output is ever replaced: an existing ``target`` must be missing, an empty
    folder, or pass ``vet`` (default: :func:`inventory_problem` with ``kind``), checked before the
    build and again before the swap; otherwise ConfigError names the path and why. The built
    folder must pass ``vet`` too (ValueError otherwise: a bug of ``build``), so the next save can
    replace it. After a successful swap, leftover ``.NAME.new.*`` folders of earlier crashed saves
    of the same target are removed.

    An OSError while building or swapping (disk full, ...) removes the half-built folder, leaves
    the previous ``target`` as it was and raises :class:`OutputWriteError` naming ``target`` and
    saying so; ``what`` (e.g. ``"map"``) words that message.
    """
    given = Path(target)
    vet = vet or (lambda p: inventory_problem(p, kind))
    recover_dir(given)
    real = real_target(given)
    if os.path.islink(given) and not os.path.lexists(real):
        raise ConfigError(f"{given}: a symlink to {real}, which does not exist")

    if real.parent == real:
        raise ConfigError(f"{given}: refusing to replace the filesystem root")

    def check(when: str) -> bool:
        why = replace_problem(real, vet)
        if why is not None:
            raise ConfigError(f"{given}: refusing to replace it{when}: {why}")
        return real.exists()

    kept = f"the previous {what} is kept" if check("") else "nothing was written there"
    old = old_path(real)
    tmp: Path | None = None
    try:
        real.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{real.name}.new.", dir=real.parent))
        os.chmod(tmp, _umask_mode(0o777))
        build(tmp)
        write_inventory(tmp, kind)
        for p in tmp.rglob("*"):
            if p.is_file():
                with open(p, "rb") as f:
                    os.fsync(f.fileno())
        _fsync_dir(tmp)
        bad = vet(tmp)
        if bad is not None:
            raise ValueError(f"atomic_replace_dir({given}): the built folder fails its check: {bad}")
        check(" (it changed while the new one was built)")
        if os.path.lexists(old):
            why = replace_problem(old, vet)
            if why is not None:
                raise ConfigError(f"{old}: refusing to remove this leftover of a save: {why}")
            shutil.rmtree(old)
        _swap(tmp, real, old)
    except OSError as exc:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        err = OutputWriteError(
            f"{given}: could not write the {what} ({exc.strerror or exc}); {kept}"
        )
        err.errno = exc.errno
        raise err from exc
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(real.parent)
    shutil.rmtree(old, ignore_errors=True)
    for stale in temp_dirs(real):
        shutil.rmtree(stale, ignore_errors=True)
    return given


def _swap(new: Path, target: Path, old: Path) -> None:
    """Rename ``target`` (if any) to ``old`` and ``new`` to ``target``; if the second rename
    fails, put ``old`` back before raising."""
    moved = target.exists()
    if moved:
        os.replace(target, old)
    try:
        os.replace(new, target)
    except OSError:
        if moved and not os.path.lexists(target):
            os.replace(old, target)
        raise


def recover_dir(target: str | Path) -> None:
    """If a crash happened between the two renames of atomic_replace_dir (``target`` missing,
    ``.NAME.old`` present), put the old copy back. A symlink ``target`` is followed."""
    real = real_target(target)
    old = old_path(real)
    if not os.path.lexists(real) and old.is_dir() and not old.is_symlink():
        os.replace(old, real)
