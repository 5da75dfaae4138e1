"""The project's one atomic JSON file writer.

A reader of the file (a resumed sweep, ``riskgame report``, ``riskgame solve``, a tool tailing a
run's ``run.json``) sees the old content or the new, never a half-written file: the text goes to
a temporary file in the same folder, which then replaces the target by ``os.replace`` (atomic on
POSIX and Windows within one file system). Atomic against readers and a crash of the writing
process; not made durable against a power loss (no ``fsync``: run logs rewrite ``run.json``
every few steps).
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path


def write_json(path: str | os.PathLike, obj: object, *, indent: int | None = None, sort_keys: bool = False,
               allow_nan: bool = True) -> Path:
    """Write ``obj`` as JSON (one trailing newline) to ``path`` atomically; the path written.

    ``indent``, ``sort_keys``, ``allow_nan``: as :func:`json.dumps`. The folder is created if
    needed. The object is serialized before any file is touched, so an object ``json`` cannot
    write (``TypeError``, or ``ValueError`` for NaN with ``allow_nan=False``) leaves the target
    as it was and no temporary file behind. The temporary file is
    ``.<name>.<pid>.<thread>.tmp`` beside the target (unique per writing thread, so concurrent
    writers of one target never share one; the last ``os.replace`` wins) and has the ordinary
    permissions of a new file.
    """
    path = Path(path)
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=allow_nan) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
