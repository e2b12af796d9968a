"""Outputs that never destroy an input and never look complete when they are not.

Every file socc writes for a user (detection tables, archives, reports) goes through
:func:`partial_output`: it is written as ``<name>.partial`` beside its final name and renamed
to that name only when the work has finished. A run that is interrupted (Ctrl-C, SIGTERM) or
fails part way (an unreadable chunk of the input) leaves ``<name>.partial`` and says so; an
existing file of the final name is untouched until the rename, so ``--overwrite`` of a run that
then fails loses nothing either. An output that resolves to one of the inputs (the same path,
a symbolic link to it, a hard link) is refused whatever the flags.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

__all__ = ["OutputError", "check_output", "partial_output", "partial_path", "write_text", "save_figure"]

SUFFIX = ".partial"


class OutputError(ValueError):
    """An output that would destroy an input or an existing file."""


def partial_path(path) -> Path:
    """``<path>.partial``: where an output lives until it is complete."""
    path = Path(path)
    return path.with_name(path.name + SUFFIX)


def _same(a: Path, b: Path) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output(path, inputs=(), *, overwrite=False, what="output") -> Path:
    """Refuse ``path`` if it is one of ``inputs`` (or its partial file), or exists without
    ``overwrite``; returns it as a Path."""
    path = Path(path)
    for source in inputs:
        source = Path(source)
        if _same(path, source) or _same(partial_path(path), source):
            raise OutputError(f"{what} {path} is the input {source}; choose another name (an input is never "
                              "overwritten, whatever the flags)")
    if path.is_dir():
        raise OutputError(f"{what} {path} is a folder; give a file name")
    if path.exists() and not overwrite:
        raise OutputError(f"{path} exists; pass --overwrite to replace it")
    return path


@contextmanager
def partial_output(path, inputs=(), *, overwrite=False, what="output"):
    """Yield ``<path>.partial`` to write to; rename it to ``path`` when the block ends normally.

    On an exception (KeyboardInterrupt included) the partial file stays, the exception gets a
    note naming it, and it propagates.
    """
    path = check_output(path, inputs, overwrite=overwrite, what=what)
    if not path.parent.is_dir():
        raise OutputError(f"the folder of {what} {path} does not exist ({path.parent}); create it first")
    temporary = partial_path(path)
    if temporary.exists():  # a leftover of an earlier run of ours that did not finish
        temporary.unlink()
    try:
        yield temporary
    except BaseException as error:
        if temporary.exists():
            error.add_note(f"what was written before is in {temporary} (incomplete)")
        raise
    if temporary.exists():
        os.replace(temporary, path)


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` through ``<path>.partial`` and a rename: a reader sees the old
    file or the whole new one, never a part."""
    path = Path(path)
    temporary = partial_path(path)
    temporary.write_text(text)
    os.replace(temporary, path)
    return path


def save_figure(figure, path, **options) -> Path:
    """``figure.savefig`` through ``<path>.partial`` and a rename (see :func:`write_text`)."""
    path = Path(path)
    temporary = partial_path(path)
    figure.savefig(temporary, format=path.suffix.lstrip(".") or "png", **{"dpi": 110, **options})
    os.replace(temporary, path)
    return path
