"""Safe outputs: every file the program writes goes through :func:`atomic_write` (a temporary file in the
same folder, flushed and fsynced, then ``os.replace``d over the target), so a killed run leaves either the old
file or the new one, never a truncated one. Folders the program writes into are marked with :data:`OWNED_MARKER`: a
manifest of the entries the program wrote there (every :func:`atomic_write` registers its file with the nearest
marked folder above it) and whether the program created the folder. :func:`remove_owned` removes only those
entries, and the folder itself only when the program created it and nothing else is left in it. An output is
never written onto one of the command's inputs (:func:`check_output_apart`). Names that become file or folder
names (split names, method names) are checked by :func:`check_plain_name`."""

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

from hccepose.core.errors import ConfigError, IncompleteSplitError

#: file in a folder the program wrote into; JSON {"made_by": COMMAND, "created": bool, "files": [names the
#: program wrote there (files and folders, relative to the folder)], ...}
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
    if path.name != OWNED_MARKER:
        note_written(path)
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
    """The marker of an owned folder ({"made_by": ..., "files": [...], "created": ...}), or None when the folder
    carries none (an unreadable marker reads as ``{"made_by": "unknown"}``: owned, with no manifest)."""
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


def _manifest(owner: dict | None) -> list[str]:
    """The entries an owner marker lists: relative paths without ``..``, never the marker itself."""
    files = owner.get("files", []) if owner else []
    out = []
    for name in files if isinstance(files, list) else []:
        if isinstance(name, str) and name and not os.path.isabs(name) and ".." not in Path(name).parts \
                and name != OWNED_MARKER and name not in out:
            out.append(name)
    return out


def _write_marker(folder: Path, data: dict) -> None:
    atomic_write_json(folder / OWNED_MARKER, data)


def note_written(path: str | Path) -> None:
    """Register ``path`` (about to be written) in the manifest of the nearest marked folder above it, as the
    entry directly below that folder (``a/b/c.png`` under a marked ``a`` registers ``b``). Nothing when no folder
    above carries a marker. Writers of files that bypass :func:`atomic_write` (appended logs, tensorboard
    folders, folders made with mkdir) call it themselves."""
    path = Path(path)
    child, parent = path, path.parent
    for _ in range(64):
        owner = read_owner(parent) if parent.is_dir() else None
        if owner is not None:
            name = child.name
            files = _manifest(owner)
            if name not in files and name != OWNED_MARKER:
                _write_marker(parent, {**owner, "files": [*files, name]})
            return
        if parent.parent == parent:
            return
        child, parent = parent, parent.parent


def mark_owned(folder: str | Path, made_by: str, files: list[str] | None = None, **extra: Any) -> Path:
    """Create ``folder`` (if needed) and write its marker; returns the folder. The marker records whether this
    call created the folder (missing or empty: ``created``) and keeps the manifest of an earlier marker of the
    same command, plus ``files``. A folder marked by another command is refused (FileExistsError): its
    manifest is that command's. The folder is registered with the nearest marked folder above it."""
    folder = Path(folder)
    owner = read_owner(folder) if folder.is_dir() else None
    if owner is not None and owner.get("made_by") != made_by:
        raise FileExistsError(f"{folder} was made by {owner.get('made_by')!r}, not by {made_by!r}; refusing to "
                              f"write into it: choose another folder")
    created = (not folder.exists() or _is_empty_dir(folder)) if owner is None else bool(owner.get("created"))
    note_written(folder)
    folder.mkdir(parents=True, exist_ok=True)
    listed = _manifest(owner) + [f for f in (files or []) if f not in _manifest(owner)]
    _write_marker(folder, {**(owner or {}), "made_by": made_by, **extra, "created": created, "files": listed})
    return folder


def _is_empty_dir(folder: Path) -> bool:
    return folder.is_dir() and not any(folder.iterdir())


def ensure_owned_or_new(folder: str | Path, made_by: str, what: str) -> None:
    """Refuse (FileExistsError naming ``what``) a folder that exists and is not empty unless ``made_by`` (any
    hccepose command when empty) marked it."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{what}: {folder} exists and is not a folder")
    if not folder.is_dir() or _is_empty_dir(folder):
        return
    owner = read_owner(folder)
    if owner is None:
        raise FileExistsError(f"{what}: {folder} exists and was not made by hccepose (no {OWNED_MARKER} "
                              f"file in it); refusing to replace it: choose another folder or remove it yourself")
    if made_by and owner.get("made_by") != made_by:
        raise FileExistsError(f"{what}: {folder} was made by {owner.get('made_by')!r}, not by {made_by!r}; "
                              f"refusing to write into it or remove it: choose another folder")


def remove_owned(folder: str | Path, what: str, made_by: str | None = None) -> bool:
    """Remove what hccepose wrote in ``folder``: the entries its marker lists (a listed folder that carries its
    own marker recursively so, an unmarked listed folder whole), then the folder itself when hccepose created it
    and nothing else is left (else the folder stays, with its marker and an empty manifest). An empty folder is
    removed. FileExistsError naming ``what`` for a folder without a marker that is not empty, one made by
    another command than ``made_by`` (when given), or a marker without a manifest (an older hccepose's: remove
    it yourself). Returns True when something was removed."""
    folder = Path(folder)
    if not folder.exists() and not folder.is_symlink():
        return False
    if folder.is_symlink() or not folder.is_dir():
        raise FileExistsError(f"{what}: {folder} is not a folder made by hccepose; refusing to remove it")
    owner = read_owner(folder)
    if owner is None:
        if _is_empty_dir(folder):
            folder.rmdir()
            return True
        ensure_owned_or_new(folder, "", what)
    assert owner is not None
    if made_by is not None and owner.get("made_by") != made_by:
        raise FileExistsError(f"{what}: {folder} was made by {owner.get('made_by')!r}, not by {made_by!r}; "
                              f"refusing to remove anything in it: choose another folder")
    if not isinstance(owner.get("files"), list):
        raise FileExistsError(f"{what}: {folder} carries a marker without the list of the files hccepose wrote "
                              f"(an older version's, or unreadable); refusing to remove it: remove it yourself")
    for name in _manifest(owner):
        _remove_entry(folder / name, what)
    leftover = [p for p in folder.iterdir() if p.name != OWNED_MARKER]
    if not leftover and owner.get("created"):
        (folder / OWNED_MARKER).unlink()
        folder.rmdir()
    else:
        _write_marker(folder, {**owner, "files": []})
    return True


def _remove_entry(target: Path, what: str) -> None:
    if target.is_symlink() or target.is_file():
        target.unlink()
    elif target.is_dir():
        if read_owner(target) is not None:
            remove_owned(target, what)
        else:
            shutil.rmtree(target)


def check_output_apart(out: str | Path, inputs: dict[str, Any], field: str) -> None:
    """Refuse (ConfigError naming the output setting ``field``) an output folder ``out`` that is one of the
    inputs (``{setting: path or paths}``) or lies inside an input folder (a dataset)."""
    out_r = Path(out).resolve()
    for name, value in inputs.items():
        paths = value if isinstance(value, (list, tuple)) else [value]
        for p in paths:
            if p is None or str(p) == "":
                continue
            p_r = Path(p).resolve()
            if p_r == out_r:
                raise ConfigError(f"{out} is also the input {name} ({p}); refusing to write onto an input: "
                                  f"choose another output folder", field=field)
            if p_r.is_dir() and out_r.is_relative_to(p_r):
                raise ConfigError(f"{out} lies inside the input {name} ({p}); refusing to write into an input "
                                  f"folder: choose an output folder outside it", field=field)


def claim_output_folder(folder: str | Path, made_by: str, what: str, apart: dict[str, Any] | None = None) -> Path:
    """A folder for an output that ``made_by`` refills as a whole: a new or empty folder is created and marked; one
    ``made_by`` marked before loses the entries its manifest lists (then refilled); any other folder is refused
    (FileExistsError naming ``what``: only folders the command created are marked). ``apart``: inputs
    ``{setting: path}`` the folder must not be or lie in (:func:`check_output_apart`, field ``out``)."""
    folder = Path(folder)
    check_output_apart(folder, apart or {}, "out")
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{what}: {folder} exists and is not a folder")
    owner = read_owner(folder) if folder.is_dir() else None
    if owner is not None and owner.get("made_by") == made_by and isinstance(owner.get("files"), list):
        for name in _manifest(owner):
            _remove_entry(folder / name, what)
        _write_marker(folder, {**owner, "files": []})
        return folder
    if folder.is_dir() and not _is_empty_dir(folder):
        who = f"made by {owner.get('made_by')!r}" if owner else "not made by hccepose"
        held = sorted(p.name for p in folder.iterdir() if p.name != OWNED_MARKER)
        raise FileExistsError(f"{what}: {folder} holds {', '.join(held[:3])}{', ...' if len(held) > 3 else ''} and "
                              f"was {who}; refusing to write into it: choose a new or empty folder")
    return mark_owned(folder, made_by)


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
    created = not folder.exists() or _is_empty_dir(folder)
    if owner is not None and owner.get("made_by") == made_by:
        created = bool(owner.get("created"))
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
    note_written(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _write_marker(folder, {"made_by": made_by, "created": created, "files": list(files),
                           "complete_file": complete_file})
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


def check_split_complete(split_dir: str | Path) -> None:
    """Refuse (IncompleteSplitError) a split folder whose marker names a completion record (``complete_file``,
    written last by the command that made it) that is missing or lacks ``"complete": true``. A split without a
    marker (a BOP dataset) or with one that names no record (an earlier version's) passes."""
    split_dir = Path(split_dir)
    owner = read_owner(split_dir)
    name = owner.get("complete_file") if owner else None
    if not isinstance(name, str) or not name:
        return
    record = split_dir / name
    try:
        done = json.loads(record.read_text(encoding="utf-8")).get("complete") is True if record.is_file() else False
    except (OSError, ValueError, AttributeError):
        done = False
    if not done:
        settings = owner.get("settings") if isinstance(owner.get("settings"), dict) else {}
        made_by = str(owner.get("made_by", "hccepose"))
        raise IncompleteSplitError(
            f"split {split_dir.name!r} of {split_dir.parent} is incomplete: {made_by} started writing it and did "
            f"not finish ({record.name} is missing)", command=made_by.removeprefix("hccepose ").strip(),
            settings={"out": str(split_dir.parent), **settings})
