"""An output folder belongs to one run: one writer at a time, one run identity.

**The lock.** ``recovlm run``, ``recovlm bench`` and the task-level suites hold an exclusive
``fcntl.flock`` on ``DIR/.recovlm.lock`` for as long as they write to ``DIR``; a second writer
is refused at once with one line naming the holder's pid. The kernel drops a flock when its
process dies (even by SIGKILL), so a lock file left behind by a killed run is stale by
construction and the next run takes it over; the pid written in the file is only there for the
message. (flock is advisory and local: a folder on a network file system shared between
machines is not protected.)

**The identity.** ``DIR/run.json`` records what the results in ``DIR`` are results *of*:
``kind`` (motion or task level), task, policy, strategy, model, run seed, the options that
change answers (image size, replanning rounds...), and the record schema. ``--resume`` compares
it with the run being started and refuses a mismatch in one line that names every field that
differs, so a summary never counts episodes of another run. A folder that holds episodes
but no ``run.json`` is refused: its records cannot say which model, strategy parts and
options made them.

**The provenance.** ``run.json`` also records the software the episodes were made with
(:mod:`recovlm.eval.provenance`: versions, the C library, the CPU's FMA, the GL renderer, the
BLAS kernel...). A resume on a setup that differs in a way that can change episodes (another
MuJoCo, Mesa or renderer, another recovlm...) is refused in one line naming each difference,
unless the caller accepts it (``--accept-provenance``, :func:`accept_provenance_changes`);
every resume whose provenance differs at all, accepted or harmless, is appended to
``provenance_resumed`` so the folder says what made each of its parts.
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

from recovlm.eval import provenance
from recovlm.eval.records import RECORD_SCHEMA, write_json_atomic

LOCK_FILE = ".recovlm.lock"
RUN_FILE = "run.json"

#: set by ``--accept-provenance``: a resume may add episodes made on a setup that differs
_accept_provenance = False


def accept_provenance_changes(accept: bool = True) -> None:
    """Let resumes in this process add to folders whose episodes another setup made (the
    command line's ``--accept-provenance``; process-wide, since sweeps open folders from
    threads)."""
    global _accept_provenance
    _accept_provenance = bool(accept)


class OutputDirError(RuntimeError):
    """The output directory cannot be used (unwritable, busy, or holds another run)."""


class OutputLock:
    """An exclusive lock on an output folder, held until :meth:`release` (or process death)."""

    def __init__(self, out: Path) -> None:
        import fcntl

        self.out = Path(out)
        self.path = self.out / LOCK_FILE
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise OutputDirError(f"cannot write to output directory {self.out}: "
                                 f"{err.strerror or err}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            holder = ""
            try:
                holder = os.read(fd, 200).decode("utf-8", "replace").split()[0]
            except (OSError, IndexError):
                pass
            os.close(fd)
            if err.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                who = f" (pid {holder})" if holder else ""
                raise OutputDirError(f"{self.out} is in use by another recovlm run{who}; wait "
                                     "for it to finish or choose another --out") from None
            raise OutputDirError(f"cannot lock output directory {self.out}: "
                                 f"{err.strerror or err}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> "OutputLock":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


def lock_output(out: Path) -> OutputLock:
    """Take ``out``'s lock or raise :class:`OutputDirError` (another writer holds it)."""
    return OutputLock(out)


def _show(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def identity_diff(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """``field: 'old' there, 'new' here`` for every field whose value differs."""
    diffs = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [f"{key}.{d}" for d in identity_diff(a, b)]
        elif a != b:
            diffs.append(f"{key}: {_show(a)} there, {_show(b)} here")
    return diffs


def check_identity(out: Path, identity: dict[str, Any], records: list[dict[str, Any]]) -> None:
    """Refuse to add to ``out`` when it holds results of another run; else write ``run.json``.

    ``records`` are the episodes already in the folder's log. Without records the folder holds
    no results, and ``run.json`` is simply (re)written for this run.
    """
    out = Path(out)
    path = out / RUN_FILE
    here = provenance.collect()
    wanted: dict[str, Any] = {"record_schema": RECORD_SCHEMA, "identity": identity,
                              "provenance": here}
    if records:
        diffs: list[str] = []
        schemas = sorted({int(r.get("record_schema", 1)) for r in records})
        if schemas != [RECORD_SCHEMA]:
            diffs.append(f"record_schema: {schemas} there, {RECORD_SCHEMA} here")
        stored = None
        if path.exists():
            try:
                stored = json.loads(path.read_text(encoding="utf-8"))
                if not isinstance(stored, dict) or not isinstance(stored.get("identity"), dict):
                    raise ValueError("no 'identity' object")
            except (OSError, ValueError) as err:
                raise OutputDirError(f"{path} cannot be read ({err}); it says which run the "
                                     f"episodes in {out} belong to, so they cannot be resumed "
                                     "safely: choose another --out") from None
            diffs += identity_diff(stored["identity"], identity)
        else:  # records with no run.json: which run made them cannot be known
            raise OutputDirError(
                f"{out} holds {len(records)} finished episodes but no {RUN_FILE}, so what they "
                "are results of (model, strategy parts, options, seed) cannot be checked and "
                "another run's episodes could be counted with these: choose another --out")
        if diffs:
            raise OutputDirError(f"{out} holds results of another run ({'; '.join(diffs)}); "
                                 "resume it with the same options or choose another --out")
        if stored is not None:
            wanted = _resumed_provenance(out, stored, wanted)
        if stored == wanted:
            return
    try:
        write_json_atomic(path, wanted)
    except OSError as err:
        raise OutputDirError(f"cannot write to output directory {out}: "
                             f"{err.strerror or err}") from None


def check_recorded_identity(out: Path, identity: dict[str, Any], resumes_results: bool,
                            what: str, other: str | None = None) -> None:
    """For folders whose results are not an episode log (``cases``, ``optimize``): when
    ``resumes_results`` (a ``--resume`` into a folder that holds ``what``), its ``run.json``
    must hold ``identity``, refused in one line naming each difference, or where it is
    missing; otherwise ``run.json`` is (re)written. ``other`` names them when they are
    another run's (default: "WHAT of another run")."""
    out = Path(out)
    path = out / RUN_FILE
    if resumes_results:
        try:
            stored = json.loads(path.read_text(encoding="utf-8"))["identity"]
        except (OSError, ValueError, KeyError, TypeError):
            raise OutputDirError(f"{out} holds {what} but no readable {RUN_FILE}, so what made "
                                 "them cannot be checked: choose another --out") from None
        diffs = identity_diff(stored, identity)
        if diffs:
            raise OutputDirError(f"{out} holds {other or what + ' of another run'} "
                                 f"({'; '.join(diffs)}); "
                                 "resume it with the same options or choose another --out")
        return
    try:
        write_json_atomic(path, {"identity": identity})
    except OSError as err:
        raise OutputDirError(f"cannot write to output directory {out}: "
                             f"{err.strerror or err}") from None


def _resumed_provenance(out: Path, stored: dict[str, Any], wanted: dict[str, Any]
                        ) -> dict[str, Any]:
    """The ``run.json`` a resume leaves: the first run's provenance kept, this setup's added
    to ``provenance_resumed`` where it differs; refused where it differs in a way that can
    change episodes and the caller has not accepted that."""
    first = stored.get("provenance")
    if not isinstance(first, dict):  # written before provenance was recorded: start it now
        return {**stored, "provenance": wanted["provenance"]}
    here = wanted["provenance"]
    history = [h for h in stored.get("provenance_resumed", []) if isinstance(h, dict)]
    last = history[-1]["provenance"] if history else first
    if here == last:
        return stored
    changes = provenance.episode_changes(first, here)
    if changes and not _accept_provenance:
        raise OutputDirError(f"{out}'s episodes were made on another setup ({'; '.join(changes)}),"
                             " so this machine would not give the same episodes: resume it where "
                             "it ran, choose another --out, or pass --accept-provenance to add "
                             "to it anyway")
    history.append({"provenance": here, "episode_changes": changes})
    return {**stored, "provenance": first, "provenance_resumed": history}
