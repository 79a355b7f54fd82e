"""Results folders: safe paths, ownership, locking, atomic files with checksums.

A results folder is jaxmpc's when it holds a `meta.json` whose `"written_by"` is
`"jaxmpc"`. Only such a folder is ever removed (`--force`), and only after saying
so. Names that become path components are plain names (`schema.is_plain_name`);
`output_dir` refuses any that would resolve outside the parent folder.

Each chunk file `chunks/<name>.parquet` is written atomically (temporary file,
fsync, rename) and then gets a sidecar `<name>.parquet.sha256` with its SHA-256, so
that a resumed run can tell a finished chunk from a missing, truncated or corrupt
one (`chunk_is_valid`). Sidecars rather than one index in `meta.json` keep several
processes that share a folder (one per host, each with its own chunks) from racing
on one file.

`FolderLock` stops two writers on one folder: an exclusive writer holds `.lock`
(its host and pid); processes that split the chunks between them (`share=True`)
each hold `.lock-share-<host>-<pid>-<tag>`. A lock whose process is gone is taken over.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import uuid
from pathlib import Path
from typing import Any, Callable

from jaxmpc.io.schema import is_plain_name

MARKER = "jaxmpc"


class OutputError(ValueError):
    """A refused output path (its message names the path)."""


def output_dir(parent: str | Path, name: str) -> Path:
    """`parent/name`, refusing a name that is not a plain name or that resolves
    outside `parent`.

    Raises:
      OutputError: naming the name and the parent.
    """
    if not is_plain_name(name):
        raise OutputError(f"name: got {name!r}; expected a plain name (letters, digits, '_', "
                          "'-', '.'; no path separators), so that it stays inside "
                          f"{Path(parent)}")
    parent = Path(parent).resolve()
    out = (parent / name).resolve()
    if not out.is_relative_to(parent) or out == parent:
        raise OutputError(f"name: got {name!r}; it resolves to {out}, outside {parent}")
    return out


def is_ours(folder: str | Path) -> bool:
    """True when `folder` holds a meta.json that jaxmpc wrote."""
    meta = Path(folder) / "meta.json"
    try:
        return json.loads(meta.read_text()).get("written_by") == MARKER
    except (OSError, ValueError, AttributeError):
        return False


def clear(folder: str | Path, say: Callable[[str], None] = print) -> None:
    """Removes a results folder that jaxmpc wrote (`--force`), saying what it removed.

    Raises:
      OutputError: when `folder` is not a jaxmpc results folder (no meta.json of
        ours): nothing is removed.
    """
    folder = Path(folder)
    if not folder.exists():
        return
    if not folder.is_dir() or not is_ours(folder):
        raise OutputError(f"{folder}: exists and was not written by jaxmpc (no meta.json of "
                          "ours); refusing to remove it: choose another --out or name")
    files = sum(1 for p in folder.rglob("*") if p.is_file())
    shutil.rmtree(folder)
    say(f"   removed {folder} ({files} files written by an earlier jaxmpc run)")


def write_atomic(path: Path, write: Callable[[Path], Any]) -> None:
    """Writes `path` through a temporary file, fsync and rename (all or nothing)."""
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    write(tmp)
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json(path: Path, data: dict) -> None:
    """Atomic JSON file."""
    write_atomic(path, lambda p: p.write_text(json.dumps(data, indent=2)))


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def write_chunk(path: Path, write: Callable[[Path], Any]) -> None:
    """Writes a chunk file atomically, then its checksum sidecar."""
    write_atomic(path, write)
    digest = sha256(path)
    write_atomic(_sidecar(path), lambda p: p.write_text(digest + "\n"))


def chunk_is_valid(path: Path) -> tuple[bool, str]:
    """(valid, why not): the chunk exists and matches its recorded checksum."""
    if not path.exists():
        return False, "missing"
    side = _sidecar(path)
    if not side.exists():
        return False, "no checksum recorded (interrupted while writing)"
    if side.read_text().strip() != sha256(path):
        return False, "checksum mismatch (truncated or corrupt)"
    return True, ""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class FolderLock:
    """A writer's lock on a results folder (see the module docstring).

    Use as a context manager. Raises OutputError when another live writer holds
    the folder (exclusive lock, or, for an exclusive writer, any live share lock).
    """

    def __init__(self, folder: str | Path, share: bool = False):
        self.folder = Path(folder)
        self.share = share
        self.host = socket.gethostname()
        name = f".lock-share-{self.host}-{os.getpid()}-{uuid.uuid4().hex[:8]}" if share else ".lock"
        self.path = self.folder / name

    def _holder(self, path: Path) -> str | None:
        """'host pid N' of a live holder of `path`, else None (a stale lock is removed)."""
        try:
            host, pid = path.read_text().split()
            pid = int(pid)
        except (OSError, ValueError):
            return None
        if host == self.host and not _alive(pid):
            path.unlink(missing_ok=True)
            return None
        return f"host {host} pid {pid}"

    def __enter__(self) -> "FolderLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        holder = self._holder(self.folder / ".lock")
        if holder is not None:
            raise OutputError(f"{self.folder}: in use by another jaxmpc process ({holder}); "
                              "wait for it, or remove its .lock if that process is gone")
        if not self.share:
            for other in self.folder.glob(".lock-share-*"):
                holder = self._holder(other)
                if holder is not None:
                    raise OutputError(f"{self.folder}: in use by a jaxmpc process sharing its "
                                      f"chunks ({holder})")
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            raise OutputError(f"{self.folder}: in use by another jaxmpc process "
                              f"({self.path.name} appeared meanwhile)") from None
        with os.fdopen(fd, "w") as f:
            f.write(f"{self.host} {os.getpid()}\n")
        return self

    def __exit__(self, *exc) -> None:
        self.path.unlink(missing_ok=True)


def machine_metadata() -> dict:
    """Versions, git commit, devices and platform, for a results folder's meta.json."""
    import importlib.metadata as md
    import platform
    import subprocess

    import jax

    versions = {}
    for pkg in ("jax", "jaxlib", "numpy", "optax", "mujoco", "mujoco-mjx", "pyarrow"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "written_by": MARKER,
        "versions": versions,
        "git_commit": commit or "unknown",
        "devices": [str(d) for d in jax.local_devices()],
        "platform": platform.platform(),
        "x64": bool(jax.config.jax_enable_x64),
    }


__all__ = ["FolderLock", "MARKER", "OutputError", "chunk_is_valid", "clear", "is_ours",
           "machine_metadata", "output_dir", "sha256", "write_atomic", "write_chunk",
           "write_json"]
