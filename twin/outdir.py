"""Output folders: where a command may write, and the rule that it never loses a user's file.

Every command that writes a folder (run, study, sensitivity, optimize, validate, tune) claims it
with :func:`claim` *before* any work, and writes inside it only through :func:`write_text`,
:func:`savefig`, :func:`replacing` and :func:`adopt`:

- the folder is checked first: it is not the current directory, one of its parents, the
  repository root or one of its parents; it is a folder (or can be made); it is writable.
  Each failure is a one-line :class:`~twin.errors.OutputError` naming the path.
- a folder hevtwin wrote carries a manifest, ``.hevtwin-manifest.json``, listing the files it
  wrote there. Writing again replaces only those files, each atomically (written beside, then
  renamed over), and leaves every other file alone.
- a non-empty folder without the manifest is refused (``--force`` writes into it all the same,
  still never over a file it did not write).

Nothing here deletes a file that is not in the manifest.
"""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Iterable, Iterator

from .errors import OutputError

MANIFEST = ".hevtwin-manifest.json"
#: the repository root (never a target: a run there would write among the sources)
PROJECT_ROOT = Path(__file__).resolve().parents[1]
#: names a folder may hold without making it "non-empty" for the manifest rule
_IGNORED = {MANIFEST, ".study.lock"}
_TMP_PREFIX = ".hevtwin-tmp-"


def _file_mode() -> int:
    """The mode a plain open() would give a new file (mkstemp makes them 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _temp_file(folder: Path, suffix: str = "") -> Path:
    fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=suffix, dir=folder)
    os.close(fd)
    os.chmod(tmp, _file_mode())
    return Path(tmp)


def _forbidden(path: Path) -> str | None:
    """Why ``path`` (resolved) can never be an output folder, or None."""
    cwd = Path.cwd().resolve()
    if path == cwd:
        return "is the current directory"
    if path in cwd.parents:
        return "holds the current directory"
    if path == PROJECT_ROOT:
        return "is the repository root"
    if path in PROJECT_ROOT.parents:
        return "holds the repository"
    if path == Path.home().resolve():
        return "is the home directory"
    return None


def results_name(stem: str, overrides: dict | None = None) -> str:
    """The default results folder's name of a scenario or spec file ``stem`` run with ``overrides``
    (--set): the stem alone without overrides, else the stem and a short hash of the overrides, so
    runs of one file with different overrides never share (and overwrite) one folder."""
    if not overrides:
        return stem
    import hashlib
    blob = json.dumps(overrides, sort_keys=True, default=str).encode()
    return f"{stem}-{hashlib.sha256(blob).hexdigest()[:8]}"


def check_creatable(path: Path, shown: Path, option: str = "--out") -> None:
    """A folder ``path`` (absolute) exists or can be made: its nearest existing ancestor (itself,
    if it exists) is a writable folder."""
    base = path
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise OutputError(f"{option} {shown}: {base} is a file, not a folder")
    _probe_writable(base, shown, option)


def _probe_writable(folder: Path, shown: Path, option: str = "--out") -> None:
    """Create and remove a temporary entry in ``folder``: the one sure test of writability."""
    try:
        probe = tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=folder)
        os.rmdir(probe)
    except OSError as exc:
        where = "" if folder == Path(os.path.abspath(shown)) else f" (in {folder})"
        raise OutputError(f"{option} {shown}: cannot write there{where}: {exc.strerror or exc}") from None


def read_manifest(folder: Path) -> set[str] | None:
    """The files hevtwin wrote in ``folder`` (relative POSIX paths), or None without a manifest."""
    m = folder / MANIFEST
    if not m.is_file():
        return None
    try:
        data = json.loads(m.read_text(encoding="utf-8"))
        return {str(f) for f in data["files"]}
    except (OSError, ValueError, KeyError, TypeError):
        raise OutputError(f"output folder {folder}: its {MANIFEST} is unreadable; "
                          "remove it by hand or choose another --out") from None


def _foreign_entries(folder: Path) -> list[str]:
    """Top-level entries of a folder without a manifest, less hevtwin's own (its lock, temporary
    files, nested results folders with their own manifest)."""
    return sorted(e.name for e in folder.iterdir()
                  if e.name not in _IGNORED and not e.name.startswith(_TMP_PREFIX)
                  and not (e.is_dir() and (e / MANIFEST).is_file()))


def _written_by_us(real: Path, name: str, top: set[str]) -> bool:
    """Whether hevtwin wrote ``real/name``: the nearest manifest on its path (a subfolder claimed
    as a results folder of its own, else ``real``'s, ``top``) lists it."""
    parts = PurePosixPath(name).parts
    for k in range(len(parts) - 1, 0, -1):
        sub = real.joinpath(*parts[:k])
        if (sub / MANIFEST).is_file():
            return PurePosixPath(*parts[k:]).as_posix() in (read_manifest(sub) or set())
    return name in top


def claim(path: str | Path, force: bool = False, names: Iterable[str] = (), option: str = "--out",
          create: bool = True, subfolders: Iterable[str] = ()) -> Path:
    """Check ``path`` as an output folder before any work; returns its absolute path.

    ``names``: every file the command will write (relative paths, subfolders included), checked
    against foreign files of the same name up front. ``subfolders``: folders inside it that the
    command claims later as results folders of their own (a search's ``robustness/``): each is
    checked now as this folder is (a file in its place, or a folder of files hevtwin did not write
    without ``force``, is refused). ``create``: make the folder (with its manifest) now; otherwise
    only check that it can be made. Raises OutputError (one line) on any problem."""
    shown = Path(path)
    if str(path).strip() == "":
        raise OutputError(f"{option}: empty path")
    folder = Path(os.path.abspath(os.path.expanduser(str(path))))
    real = folder.resolve()
    why = _forbidden(real)
    if why:
        raise OutputError(f"{option} {shown}: {why}; choose a new or a hevtwin results folder")
    if real.exists() and not real.is_dir():
        raise OutputError(f"{option} {shown}: is a file, not a folder")
    if real.is_dir():
        _probe_writable(real, shown, option)
        ours = read_manifest(real)
        if ours is None:
            foreign = _foreign_entries(real)
            if foreign and not force:
                listed = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
                raise OutputError(f"{option} {shown}: folder holds files hevtwin did not write ({listed}); "
                                  f"choose another {option}, or --force to add results beside them")
            ours = set()
        for sub in subfolders:
            _check_subfolder(real / sub, shown, sub, force, option)
        for n in names:
            p = real / n
            if (p.is_file() or p.is_symlink()) and not _written_by_us(real, n, ours):
                raise OutputError(f"{option} {shown}: {n} exists and was not written by hevtwin; "
                                  f"choose another {option}")
            for parent in PurePosixPath(n).parents:
                if str(parent) != "." and (real / parent).is_file():
                    raise OutputError(f"{option} {shown}: {parent} is a file, where hevtwin writes a folder; "
                                      f"choose another {option}")
    else:
        check_creatable(real, shown, option)
    if create:
        make(folder)
    return folder


def _check_subfolder(sub: Path, shown: Path, name: str, force: bool, option: str) -> None:
    if sub.exists() and not sub.is_dir():
        raise OutputError(f"{option} {shown}: {name} is a file, where hevtwin writes a folder; choose another {option}")
    if sub.is_dir() and read_manifest(sub) is None and not force:
        foreign = _foreign_entries(sub)
        if foreign:
            listed = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise OutputError(f"{option} {shown}: {name}/ holds files hevtwin did not write ({listed}); "
                              f"choose another {option}, or --force to add results beside them")


def make(folder: str | Path) -> Path:
    """Create a claimed folder and its (empty) manifest if missing."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"output folder {folder}: cannot create it ({exc.strerror or exc})") from None
    if read_manifest(folder) is None:
        _write_manifest(folder, set())
    return folder


def _write_manifest(folder: Path, files: set[str]) -> None:
    tmp = _temp_file(folder)
    tmp.write_text(json.dumps({"written_by": "hevtwin", "files": sorted(files)}, indent=1) + "\n",
                   encoding="utf-8")
    os.replace(tmp, folder / MANIFEST)


def _owner(path: Path) -> tuple[Path, str]:
    """The claimed folder holding ``path`` (nearest parent with a manifest) and path's name in it."""
    path = Path(os.path.abspath(path))
    for folder in path.parents:
        if (folder / MANIFEST).is_file():
            return folder, path.relative_to(folder).as_posix()
    raise OutputError(f"{path}: not inside a folder claimed for output (internal: claim() it first)")


def _check_ours(path: Path) -> tuple[Path, str, set[str]]:
    folder, name = _owner(path)
    ours = read_manifest(folder) or set()
    if name not in ours and (path.exists() or path.is_symlink()):
        raise OutputError(f"{path}: exists and was not written by hevtwin; not replaced "
                          "(move it, or choose another --out)")
    return folder, name, ours


def adopt(*paths: str | Path) -> None:
    """Record ``paths`` (inside a claimed folder) as hevtwin's before writing them in place (a table
    appended row by row); refuses a foreign file of the same name."""
    new: dict[Path, set[str]] = {}
    for p in map(Path, paths):
        folder, name, ours = _check_ours(p)
        if name not in ours:
            new.setdefault(folder, set(ours)).add(name)
        p.parent.mkdir(parents=True, exist_ok=True)
    for folder, files in new.items():
        _write_manifest(folder, (read_manifest(folder) or set()) | files)


@contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """``with replacing(folder / "x.csv") as tmp: write tmp`` → tmp renamed over x.csv (atomic) and
    recorded in the folder's manifest. On an exception the temporary file goes and x.csv stays."""
    target = Path(path)
    _check_ours(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_file(target.parent, target.suffix)
    try:
        yield tmp
        adopt(target)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path: str | Path, text: str) -> Path:
    """Write a text file in a claimed folder atomically (UTF-8)."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def savefig(fig, path: str | Path, **kw) -> Path:
    """``fig.savefig`` into a claimed folder, atomically."""
    with replacing(path) as tmp:
        fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or None, **kw)
    return Path(path)


def copy_aside(src: str | Path, dst: str | Path) -> Path:
    """Copy ``src`` to ``dst`` in the same claimed folder (e.g. a damaged table kept to inspect)."""
    import shutil
    with replacing(dst) as tmp:
        shutil.copyfile(src, tmp)
    return Path(dst)


def retire(folder: str | Path, under: str) -> None:
    """Remove the files hevtwin wrote below the subfolder ``under`` of ``folder`` (the figures of an
    earlier report); files it did not write are never touched."""
    folder = Path(folder)
    ours = read_manifest(folder) or set()
    prefix = under.rstrip("/") + "/"
    stale = {f for f in ours if f.startswith(prefix)}
    for f in stale:
        p = folder / f
        if p.is_file() or p.is_symlink():
            p.unlink()
    if stale:
        _write_manifest(folder, ours - stale)


def is_hevtwin_fmu(path: Path) -> bool:
    """Whether ``path`` is an FMU hevtwin built (its modelDescription names the hevtwin slave)."""
    import zipfile
    try:
        with zipfile.ZipFile(path) as z:
            return b"hevtwin" in z.read("modelDescription.xml").lower()
    except (OSError, KeyError, zipfile.BadZipFile):
        return False


#: the PNG text chunk every stand-alone hevtwin figure carries (so it can be recognised and redrawn)
PNG_METADATA = {"Software": "hevtwin"}


def is_hevtwin_png(path: Path) -> bool:
    """Whether ``path`` is a figure hevtwin drew (its PNG text chunk says so)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    return head.startswith(b"\x89PNG") and b"Software\x00hevtwin" in head


@contextmanager
def staged(path: Path) -> Iterator[Path]:
    """``with staged(p) as tmp: write tmp`` → tmp renamed over p (same folder: atomic); on an
    exception p stays as it was. For single output files checked by :func:`check_output_file`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def save_figure_file(fig, path: str | Path, option: str = "OUT.png", **kw) -> Path:
    """A stand-alone figure file: checked (a folder, another suffix, a PNG hevtwin did not draw are
    refused), drawn beside and renamed over."""
    p = check_output_file(path, ".png", option, ours=is_hevtwin_png)
    with staged(p) as tmp:
        fig.savefig(tmp, format="png", metadata=PNG_METADATA, **kw)
    return p


def check_output_file(path: str | Path, suffix: str, option: str = "--out", ours=is_hevtwin_fmu) -> Path:
    """A single output file (an FMU): not a folder, named ``*suffix``, its folder writable; an
    existing file is replaced only if ``ours(path)`` says hevtwin wrote it. Returns the absolute path."""
    p = Path(os.path.abspath(os.path.expanduser(str(path))))
    if p.is_dir():
        raise OutputError(f"{option} {path}: is a folder; name the file, e.g. {Path(path) / ('hevtwin' + suffix)}")
    if p.suffix != suffix:
        raise OutputError(f"{option} {path}: the file name must end in {suffix}")
    if (p.exists() or p.is_symlink()) and not ours(p):
        raise OutputError(f"{option} {path}: exists and was not written by hevtwin; choose another name")
    check_creatable(p.parent, Path(path), option)
    return p
