"""The case-folder format of the paper's code release, read defensively.

A case is a folder named like ``pick_fail1_case1`` holding photos and a ``query.json``
(``{"system_msg": str, "query": [[text, [image names] | null], ...], "record_points"?: ...}``)
whose queries run in order as one conversation. The release's own folders are not all
consistent (some pick cases name images that are not there), so everything is checked before
a single model call is spent, and what is wrong is said in one sentence per problem.

Labels come from the folder name. Pick folders are numbered 1-4 as in the paper; place
folders may use the paper's numbers 5-8 (``place_fail7``) or count within the phase 1-4
(``place_fail3`` is failure 7); both read the same. ``pick_success`` / ``place_success``
folders are success cases (label ``none``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from recovlm.skills.failures import FailureType, Phase, failure_by_number

QUERY_FILE = "query.json"
#: the most pixels an image of a case may have, checked from its header before it is decoded
#: (the release's phone photos have 12-16 million; a decompression bomb has billions)
MAX_IMAGE_PIXELS = 64_000_000
#: the most turns a case may have by default (the release's have 6-8); each turn resends the
#: whole conversation, so a case of thousands of turns would run for hours
MAX_TURNS = 50
#: the largest query.json read
MAX_QUERY_BYTES = 2_000_000
#: the most images one turn may name, and the whole case (each request resends the
#: conversation's images, so the case's total is what its last request carries)
MAX_TURN_IMAGES = 16
MAX_CASE_IMAGES = 64
_NAME = re.compile(r"^(?P<phase>pick|place)_(?:fail(?P<num>\d+)|(?P<ok>success))"
                   r"(?:_case(?P<case>\d+))?", re.I)


class CaseFormatError(ValueError):
    """The case folder cannot be run as it is; the message says what to fix."""


class Turn(BaseModel):
    text: str
    images: list[str] = Field(default_factory=list)  # names relative to the case folder


class Case(BaseModel):
    name: str
    path: Path
    system_msg: str
    turns: list[Turn]
    record_points: Any = None
    label: FailureType | None = None
    phase: Phase | None = None
    warnings: list[str] = Field(default_factory=list)

    def image_path(self, name: str) -> Path:
        return self.path / name


def label_from_name(name: str) -> tuple[Phase | None, FailureType | None]:
    """``pick_fail2_case3`` -> ("pick", pick_multiple); unknown names give (None, None)."""
    m = _NAME.match(name)
    if not m:
        return None, None
    phase: Phase = m.group("phase").lower()  # type: ignore[assignment]
    if m.group("ok"):
        return phase, FailureType.NONE
    try:
        return phase, failure_by_number(int(m.group("num")), phase)
    except ValueError:
        return phase, None


def _safe_image(case_dir: Path, name: Any, where: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise CaseFormatError(f"{where}: an image name must be a non-empty string, got {name!r}")
    p = Path(name)
    if p.is_absolute() or name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name):
        raise CaseFormatError(f"{where}: image {name!r} is an absolute path; name a file "
                              "inside the case folder")
    if ".." in p.parts or ".." in name.replace("\\", "/").split("/"):
        raise CaseFormatError(f"{where}: image {name!r} points outside the case folder")
    root = case_dir.resolve()
    if not (case_dir / p).resolve().is_relative_to(root):  # e.g. a symlink out of the folder
        raise CaseFormatError(f"{where}: image {name!r} resolves outside the case folder")
    return name


def image_problem(path: Path, max_pixels: int = MAX_IMAGE_PIXELS) -> str | None:
    """Why ``path`` cannot be sent as an image (None when it decodes): its size read from the
    header and bounded by ``max_pixels`` before anything is decoded (a decompression bomb is
    a small file that decodes to gigabytes), then verified with PIL and decoded in full, since
    ``verify`` alone misses a truncated JPEG."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:  # reads the header only
            w, h = im.size
            if w * h > max_pixels:
                return (f"{w}x{h} = {w * h:,} pixels: more than the {max_pixels:,} pixels an "
                        "image of a case may have (a decompression bomb?)")
            im.verify()
        with Image.open(path) as im:
            im.load()
    except Image.DecompressionBombError as e:  # PIL's own, coarser bound hit first
        return (f"more than the {max_pixels:,} pixels an image of a case may have (a "
                f"decompression bomb?): {e}")
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, MemoryError) as e:
        return f"{type(e).__name__}: {e}"
    return None


def load_case(case_dir: Path, *, missing_images: str = "error", max_turns: int = MAX_TURNS
              ) -> Case:
    """Read and check one case folder.

    ``max_turns`` bounds the conversation: a case with more turns is refused (each turn
    resends the whole history, so the cost grows with the square of the turns).

    ``missing_images``: ``"error"`` rejects the case when a named image is absent;
    ``"skip"`` drops the image from its turn and records a warning (the release has such
    folders, and a run over all 24 should not need hand edits). An image that exists but does
    not decode (corrupt or truncated) is treated the same way, so it is found here and not
    after the case's first request was sent.
    """
    case_dir = Path(case_dir)
    name = case_dir.name
    data = _read_query_file(case_dir)
    system_msg = data.get("system_msg", "")
    if not isinstance(system_msg, str):
        raise CaseFormatError(f"{name}: 'system_msg' must be a string")
    query = data.get("query")
    if not isinstance(query, list) or not query:
        raise CaseFormatError(f"{name}: 'query' must be a non-empty list of "
                              "[text, [image names] or null] pairs")
    if len(query) > max_turns:
        raise CaseFormatError(f"{name}: {len(query)} turns, more than the {max_turns} a case may "
                              "have (--max-turns)")
    warnings: list[str] = []
    turns = [_turn(item, i, case_dir, missing_images, warnings) for i, item in enumerate(query)]
    total = sum(len(t.images) for t in turns)
    if total > MAX_CASE_IMAGES:
        raise CaseFormatError(f"{name}: its turns name {total} images, more than the "
                              f"{MAX_CASE_IMAGES} a case may send (every request resends "
                              "the conversation's images)")
    phase, label = label_from_name(name)
    if label is None:
        warnings.append(f"no failure label in the folder name {name!r} "
                        "(expected e.g. pick_fail1_case1 or place_fail7_case2): not graded")
    return Case(name=name, path=case_dir, system_msg=system_msg, turns=turns,
                record_points=data.get("record_points"), label=label, phase=phase,
                warnings=warnings)


def _read_query_file(case_dir: Path) -> dict[str, Any]:
    """The case's ``query.json`` as an object, bounded in size; a clear error otherwise."""
    name = case_dir.name
    query_file = case_dir / QUERY_FILE
    if not case_dir.is_dir():
        raise CaseFormatError(f"{case_dir} is not a folder")
    if not query_file.is_file():
        raise CaseFormatError(f"{name}: no {QUERY_FILE} in the case folder")
    if query_file.stat().st_size > MAX_QUERY_BYTES:
        raise CaseFormatError(f"{name}: {QUERY_FILE} is {query_file.stat().st_size:,} bytes, "
                              f"more than the {MAX_QUERY_BYTES:,} a case may have")
    try:
        data = json.loads(query_file.read_text(encoding="utf-8-sig"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise CaseFormatError(f"{name}: {QUERY_FILE} is not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise CaseFormatError(f"{name}: {QUERY_FILE} must hold an object with 'system_msg' "
                              f"and 'query', not a {type(data).__name__}")
    try:  # a lone surrogate escape ("\ud800") parses, but is not text anything can send
        json.dumps(data, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError as err:
        raise CaseFormatError(f"{name}: {QUERY_FILE} holds {err.object[err.start:err.end]!r}, "
                              "a lone surrogate escape, which is not text: fix the escape") from None
    return data


def _turn(item: Any, i: int, case_dir: Path, missing_images: str, warnings: list[str]) -> Turn:
    """``query[i]``, a ``[text, [image names] or null]`` pair, as a turn whose images exist
    and decode (one that does not is an error, or with ``skip`` a warning and left out)."""
    where = f"{case_dir.name}: query[{i}]"
    if isinstance(item, str):  # a bare text turn is unambiguous; accept it
        item = [item, None]
    if not isinstance(item, list) or len(item) not in (1, 2) or not isinstance(item[0], str):
        raise CaseFormatError(f"{where}: expected [text, [image names] or null], "
                              f"got {json.dumps(item)[:80]}")
    imgs = item[1] if len(item) == 2 else None
    if imgs is None:
        imgs = []
    elif isinstance(imgs, str):
        imgs = [imgs]
    elif not isinstance(imgs, list):
        raise CaseFormatError(f"{where}: the images must be a list of file names or null, "
                              f"got {json.dumps(imgs)[:80]}")
    if len(imgs) > MAX_TURN_IMAGES:
        raise CaseFormatError(f"{where}: names {len(imgs)} images, more than the "
                              f"{MAX_TURN_IMAGES} a turn may send")
    kept: list[str] = []
    for img in imgs:
        img = _safe_image(case_dir, img, where)
        if not (case_dir / img).is_file():
            if missing_images == "skip":
                warnings.append(f"query[{i}]: image {img!r} is missing; sent without it")
                continue
            raise CaseFormatError(f"{where}: image {img!r} does not exist in {case_dir}")
        problem = image_problem(case_dir / img)
        if problem is not None:
            if missing_images == "skip":
                warnings.append(f"query[{i}]: image {img!r} cannot be decoded ({problem}); "
                                "sent without it")
                continue
            raise CaseFormatError(f"{where}: image {img!r} cannot be decoded as an image "
                                  f"({problem}); replace the file")
        kept.append(img)
    return Turn(text=item[0], images=kept)


def _natural_key(p: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def discover_cases(dirs: list[Path]) -> list[Path]:
    """Case folders among ``dirs``: each is a case (it has a query.json or a case-like name)
    or a parent whose case folders are taken in natural order."""
    found: list[Path] = []
    seen: set[Path] = set()
    for d in map(Path, dirs):
        if not d.is_dir():
            raise FileNotFoundError(f"no such case folder: {d}")
        if (d / QUERY_FILE).exists() or _NAME.match(d.name):
            candidates = [d]
        else:
            candidates = sorted((c for c in d.iterdir() if c.is_dir() and (
                (c / QUERY_FILE).exists() or _NAME.match(c.name))), key=_natural_key)
        for c in candidates:
            r = c.resolve()
            if r not in seen:
                seen.add(r)
                found.append(c)
    return found
