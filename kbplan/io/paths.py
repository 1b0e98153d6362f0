"""Where the commands write: a result file's name and its counter when taken, a report's or
figure's, the figures of an overwritten result. Errors name the option (``--out``,
``--name``) and what it allows."""

from __future__ import annotations

from pathlib import Path

from kbplan.errors import KbplanError, UsageError

#: the names a result file (HDF5) may have
RESULT_SUFFIXES = (".h5", ".hdf5")


def check_group_name(name: str) -> None:
    """``--name`` of a simulation or closed-loop group: letters, digits, _ . - (or empty: the
    default name)."""
    if name and not name.replace("_", "").replace(".", "").replace("-", "").isalnum():
        raise KbplanError(f"--name {name!r}: letters, digits, _ . - only")


def check_result_name(out: Path) -> None:
    """A result file's name must say HDF5 (``--out plan.txt`` wrote an HDF5 file under a text
    file's name); a folder is left to ``check_writable``, whose error says what it is."""
    if out.suffix.lower() not in RESULT_SUFFIXES and not out.is_dir():
        raise UsageError(f"--out {out}: a result file is HDF5; give it a name ending in "
                         f"{' or '.join(RESULT_SUFFIXES)}")


def result_destination(out: Path, force: bool) -> tuple[Path, Path | None]:
    """:func:`destination` for a result file (:func:`check_result_name`)."""
    check_result_name(out)
    return destination(out, force)


def destination(out: Path, force: bool) -> tuple[Path, Path | None]:
    """(where the result goes, the path asked for if that was taken and --force not given):
    a taken name gets a counter (``free_path``)."""
    from kbplan.io.result import check_writable, free_path

    if out.is_dir():
        check_writable(out)  # a folder is never a result file: the error says so
    dest = out if force else free_path(out)
    check_writable(dest)
    return dest, (out if dest != out else None)


def file_destination(out: Path, force: bool) -> tuple[Path, Path | None]:
    """:func:`destination` for a file that has no figure folder (a report, a figure): a taken
    name gets a counter, <stem>_2<suffix>, ... unless ``force``."""
    from kbplan.io.result import check_writable

    dest, n = out, 1
    while not force and dest.exists():
        n += 1
        dest = out.with_name(f"{out.stem}_{n}{out.suffix}")
    check_writable(dest)
    return dest, (out if dest != out else None)


def figure_folder(asked: Path, fmt: str, force: bool) -> Path:
    """The folder for a result's figures: ``asked``, or unless ``force`` the first of
    <asked>_2, <asked>_3, ... that holds none of them."""
    from kbplan.io.plots import FIGURE_NAMES

    folder, n = asked, 1
    while not force and any((folder / f"{name}.{fmt}").exists() for name in FIGURE_NAMES):
        n += 1
        folder = asked.with_name(f"{asked.name}_{n}")
    return folder


def clear_figures(folder: Path) -> None:
    """Remove the figures of an overwritten result (every figure format), so no stale figure
    stays beside the new ones. The figures module (matplotlib) is imported only when there
    is such a folder: its import costs more than a small plan."""
    if not folder.is_dir():
        return
    from kbplan.io.plots import FORMATS

    for f in folder.iterdir():
        if f.is_file() and f.suffix.lstrip(".") in FORMATS:
            f.unlink()
