"""Safe outputs: every file the program writes goes through :func:`atomic_write` (a temporary file in the
same folder, flushed and fsynced, then ``os.replace``d over the target), so a killed run leaves either the old
file or the new one, never a truncated one. Folders the program makes are marked with :data:`OWNED_MARKER`,
and the program only ever removes folders that carry it (:func:`remove_owned`). Names that become file or
folder names (split names, method names) are checked by :func:`check_plain_name`."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.core.errors import ConfigError

#: file in a folder that the program made and may remove or refill; JSON {"made_by": ..., ...}
OWNED_MARKER = ".hccepose-owned"


@contextlib.contextmanager
def _temporary(path: Path) -> Iterator[Path]:
    """A fresh temporary path beside ``path`` with the same suffix (writers pick the format from it);
    removed if the body raises."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def _commit(tmp: Path, path: Path) -> None:
    """fsync ``tmp``, rename it over ``path`` and fsync the folder (best effort where a platform cannot)."""
    with open(tmp, "rb+") as f:
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    with contextlib.suppress(OSError):
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | Path, writer: Callable[[Path], Any]) -> Path:
    """Write ``path`` atomically: ``writer(tmp_path)`` writes a temporary file in the same folder (with the
    target's suffix, e.g. for cv2.imwrite), which is then fsynced and renamed over ``path``."""
    path = Path(path)
    with _temporary(path) as tmp:
        writer(tmp)
        _commit(tmp, path)
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write bytes atomically."""
    return atomic_write(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write text atomically."""
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path: str | Path, data: Any, indent: int | None = 2, **kwargs: Any) -> Path:
    """``json.dumps(data)`` written atomically (a serialisation error leaves the old file untouched)."""
    text = json.dumps(data, indent=indent, **kwargs)
    return atomic_write_text(path, text + "\n")


def atomic_save_npz(path: str | Path, compressed: bool = True, **arrays: Any) -> Path:
    """``np.savez[_compressed]`` written atomically to exactly ``path`` (no ``.npz`` appended)."""
    save = np.savez_compressed if compressed else np.savez

    def writer(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            save(f, **arrays)

    return atomic_write(path, writer)


# ------------------------------------------------------------------------------------------ owned folders


def check_plain_name(value: str, field: str) -> str:
    """``value`` as a single plain file/folder name (no ``/`` or ``\\``, not ``.``/``..``, not absolute, not
    empty, no NUL); ConfigError naming the setting ``field`` (e.g. ``split``) otherwise."""
    if not isinstance(value, str) or not value or value in (".", "..") or "/" in value or "\\" in value \
            or "\0" in value or os.path.isabs(value) or value != value.strip():
        raise ConfigError(f"{value!r} must be a plain name (no '/', '..', absolute path or spaces around it)",
                          field=field)
    return value


def read_owner(folder: str | Path) -> dict | None:
    """The marker of an owned folder ({"made_by": ...}), or None when the folder carries none."""
    marker = Path(folder) / OWNED_MARKER
    if not marker.is_file():
        return None
    try:
        data = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {"made_by": "unknown"}
    return data if isinstance(data, dict) else {"made_by": "unknown"}


def is_owned(folder: str | Path, made_by: str | None = None) -> bool:
    """True when ``folder`` carries the marker (and, with ``made_by``, was made by that command)."""
    owner = read_owner(folder)
    return owner is not None and (made_by is None or owner.get("made_by") == made_by)


def mark_owned(folder: str | Path, made_by: str, **extra: Any) -> Path:
    """Create ``folder`` (if needed) and write its marker; returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_json(folder / OWNED_MARKER, {"made_by": made_by, **extra})
    return folder


def _is_empty_dir(folder: Path) -> bool:
    return folder.is_dir() and not any(folder.iterdir())


def ensure_owned_or_new(folder: str | Path, made_by: str, what: str) -> None:
    """Refuse (FileExistsError naming ``what``) a folder that exists, is not empty and carries no marker."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{what}: {folder} exists and is not a folder")
    if folder.is_dir() and not _is_empty_dir(folder) and not is_owned(folder):
        raise FileExistsError(f"{what}: {folder} exists and was not made by hccepose (no {OWNED_MARKER} "
                              f"file in it); refusing to replace it: choose another folder or remove it yourself")


def remove_owned(folder: str | Path, what: str) -> bool:
    """Remove ``folder`` when it carries the marker (or is empty); FileExistsError naming ``what`` when it
    holds files the program did not make. Returns True when something was removed."""
    folder = Path(folder)
    if not folder.exists() and not folder.is_symlink():
        return False
    if folder.is_symlink() or not folder.is_dir():
        raise FileExistsError(f"{what}: {folder} is not a folder made by hccepose; refusing to remove it")
    ensure_owned_or_new(folder, "", what)
    shutil.rmtree(folder)
    return True


# ------------------------------------------------------------------------------------------ multi-file outputs


def prepare_output_folder(folder: str | Path, made_by: str, files: list[str], complete_file: str | None,
                          what: str) -> Path:
    """Make ``folder`` ready for a multi-file output of ``made_by``: a folder left by an earlier run of the same
    command loses exactly the files that run listed in its marker (``complete_file`` first, so a crash in
    between leaves an incomplete folder, never a mix that looks complete); a folder the program did not make
    is used only when none of ``files`` is in it (else FileExistsError naming ``what``). Then the marker is
    written with the new ``files`` and the name of the file that marks the output complete."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{what}: {folder} exists and is not a folder")
    owner = read_owner(folder) if folder.is_dir() else None
    if owner is not None and owner.get("made_by") == made_by:
        old = [str(f) for f in owner.get("files", []) if isinstance(f, str)]
        old = sorted(set(old), key=lambda f: f != owner.get("complete_file"))  # the completion flag first
        for name in old:
            target = folder / name
            if Path(name).name != name or name in (".", "..", OWNED_MARKER):
                continue  # only plain names this command wrote itself
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            elif target.exists() or target.is_symlink():
                target.unlink()
    elif owner is not None and folder.is_dir() and any(p.name != OWNED_MARKER for p in folder.iterdir()):
        raise FileExistsError(f"{what}: {folder} was made by {owner.get('made_by')!r}, not by {made_by!r}; "
                              f"choose another folder")
    else:
        clash = [f for f in files if (folder / f).exists()]
        if clash:
            raise FileExistsError(f"{what}: {folder} already holds {', '.join(sorted(clash))} not written by "
                                  f"hccepose (no {OWNED_MARKER} file); refusing to overwrite: choose another folder")
    mark_owned(folder, made_by, files=list(files), complete_file=complete_file)
    return folder


def check_complete(folder: str | Path, field: str | None = None) -> None:
    """Refuse (ConfigError naming the cause, and the setting ``field`` that named the folder when given) a
    multi-file output folder that is not marked complete: its marker names a completion file that is missing or
    lacks ``"complete": true``; a folder without a marker but with a ``run.json`` needs that flag too."""
    folder = Path(folder)
    owner = read_owner(folder)
    name = owner.get("complete_file") if owner is not None else None
    if name is None:
        if not (folder / "run.json").is_file():
            return
        name = "run.json"
    path = folder / str(name)
    made_by = owner.get("made_by", "hccepose") if owner else "hccepose predict"
    if not path.is_file():
        raise ConfigError(f"{folder} is incomplete: {name} is missing (the {made_by} run that writes it last "
                          f"was interrupted or is still running); run it again", field=field)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: unreadable ({exc})", field=field) from None
    if not (isinstance(data, dict) and data.get("complete") is True):
        raise ConfigError(f"{folder} is not marked complete ({name} has no \"complete\": true: written by an "
                          f"interrupted or older {made_by}); run it again", field=field)
