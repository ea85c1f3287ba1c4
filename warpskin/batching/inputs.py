"""A batch's inputs: folders, globs, USD files and manifests to :class:`BatchItem`.

An item is one input of ``warpskin decompose`` (a USD file, or a folder / glob
of OBJ/PLY/OFF frames: one sequence), the stem its outputs are named after,
and its own decompose options. :func:`collect_inputs` expands what a batch is
given; :func:`read_manifest` reads a JSON, CSV or text list of inputs with
per-item options; :func:`parse_options` checks and converts those options to
the types of :data:`OPTION_TYPES` (the fields of
:class:`~warpskin.pipeline.DecomposeJob` an item may set; the job knows their
defaults).
"""

from __future__ import annotations

import csv
import glob
import io
import json
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..io.load import USD_EXTENSIONS
from ..io.meshseq import MESH_EXTENSIONS, natural_key
from .summary import SUMMARY_STEM

#: Between the takes of one character in a text or CSV manifest's input (JSON: a list).
TAKE_SEPARATOR = ";"

#: The decompose options an item may set, with their types (manifest columns/keys): the
#: fields of :class:`~warpskin.pipeline.DecomposeJob` that decide the result.
OPTION_TYPES: dict[str, type] = {
    "bones": int,
    "max_influences": int,
    "iterations": int,
    "tolerance": float,
    "seed": int,
    "skeleton": bool,
    "fixed_lengths": bool,
    "mesh": str,
    "rest_frame": int,
    "fps": float,
    "keep_rest": bool,
}

_TRUE, _FALSE = {"1", "true", "yes", "y", "on"}, {"0", "false", "no", "n", "off"}
_FRAMES_HINT = (
    "OBJ/PLY/OFF frames are one sequence, one item: give the folder that holds them "
    "(or a folder of such folders), or list the sequence in a manifest"
)


# ------------------------------------------------------------------- the inputs


@dataclass(frozen=True)
class BatchItem:
    """One input of a batch.

    Attributes:
        input: what ``warpskin decompose`` reads: a USD file, a folder or a glob
            of OBJ/PLY/OFF frames (absolute, so that every worker finds it); or
            a tuple of them, the takes of one character (one rig, a clip each).
        name: the output stem: OUTDIR/<name>.usda and OUTDIR/<name>.json.
        options: this item's own decompose options (keys of
            :data:`OPTION_TYPES`); they override the batch-wide ones.
    """

    input: str | tuple[str, ...]
    name: str
    options: dict = field(default_factory=dict)

    def sources(self) -> tuple[str, ...]:
        """The input files, one per take."""
        return (self.input,) if isinstance(self.input, str) else tuple(self.input)


def collect_inputs(inputs: str | os.PathLike | Iterable[str | os.PathLike | BatchItem]) -> list[BatchItem]:
    """The items of a batch, in order.

    Each entry is one of:

    * a folder: its USD files (``.usd``, ``.usda``, ``.usdc``, ``.usdz``) and its
      sub-folders that hold OBJ/PLY/OFF frames (one sequence each), in natural
      order; hidden files are ignored;
    * a glob pattern: the USD files and sequence folders it matches;
    * a USD file: one item;
    * any other file: a manifest (:func:`read_manifest`);
    * a :class:`BatchItem`, as is.

    Raises:
        InputError: an entry that is missing or holds no input, loose mesh
            frames, a bad manifest, two items with the same name.
    """
    if isinstance(inputs, (str, os.PathLike, BatchItem)):
        inputs = [inputs]
    items: list[BatchItem] = []
    for entry in inputs:
        items.extend(_expand(entry))
    if not items:
        raise InputError("no inputs given")
    check_names(items)
    return items


def _expand(entry) -> list[BatchItem]:
    if isinstance(entry, BatchItem):
        return [entry]
    text = os.path.expanduser(os.fspath(entry))
    path = Path(text)
    if path.is_dir():
        return _scan_folder(path)
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix in USD_EXTENSIONS:
            return [_item(path)]
        if suffix in MESH_EXTENSIONS:
            raise InputError(_FRAMES_HINT, text)
        return read_manifest(path)
    if glob.has_magic(text):
        matches = sorted(glob.glob(text), key=natural_key)
        if not matches:
            raise InputError("no files match the pattern", text)
        items = []
        for match in matches:
            found = Path(match)
            if found.name.startswith("."):
                continue
            if found.is_dir():
                if _holds_frames(found):
                    items.append(_item(found))
            elif found.suffix.lower() in USD_EXTENSIONS:
                items.append(_item(found))
            elif found.suffix.lower() in MESH_EXTENSIONS:
                raise InputError(_FRAMES_HINT, text)
        if not items:
            raise InputError("the pattern matches no USD files or mesh-sequence folders", text)
        return items
    raise InputError("file not found", text)


def _scan_folder(folder: Path) -> list[BatchItem]:
    items, frames, stages = [], False, False
    for path in sorted(folder.iterdir(), key=lambda p: natural_key(p.name)):
        if path.name.startswith("."):
            continue  # hidden: our own temporary files among them
        if path.is_dir():
            if _holds_frames(path):
                items.append(_item(path))
        elif path.suffix.lower() in USD_EXTENSIONS:
            items.append(_item(path))
            stages = True
        elif path.suffix.lower() in MESH_EXTENSIONS:
            frames = True
    if frames:
        if stages:
            raise InputError(f"the folder holds both USD files and mesh frames; {_FRAMES_HINT}", str(folder))
        return [_item(folder)]  # the folder is one sequence
    if not items:
        raise InputError("no USD files or mesh-sequence folders in the folder", str(folder))
    return items


def _holds_frames(folder: Path) -> bool:
    try:
        return any(p.is_file() and p.suffix.lower() in MESH_EXTENSIONS for p in folder.iterdir())
    except OSError:
        return False


def _item(path: Path, options: dict | None = None, name: str | None = None) -> BatchItem:
    return BatchItem(input=os.path.abspath(path), name=name or default_name(str(path)), options=dict(options or {}))


def default_name(source: str) -> str:
    """The output stem of an input: a file's stem, a folder's name, a glob's stem without
    its frame number and wildcards (``frames/horse_*.obj`` -> ``horse``)."""
    path = Path(source.rstrip("/\\") or source)
    if path.is_dir():
        return path.resolve().name
    if glob.has_magic(source):
        stem = re.sub(r"[\d_.\-\s*?\[\]]+$", "", path.stem)
        return stem or path.parent.resolve().name
    return path.stem


def check_names(items: Sequence[BatchItem]) -> None:
    """Refuse names that are not plain file stems, or two items writing the same files."""
    seen: dict[str, str] = {}
    for item in items:
        name = item.name
        if not name or name != Path(name).name or name.startswith(".") or "/" in name or "\\" in name:
            raise InputError(f"bad output name {name!r}: a file stem without folders, not starting with '.'", item.input)
        key = name.lower()  # case-insensitive file systems
        if key == SUMMARY_STEM:
            raise InputError(f"the output name {name!r} is the batch summary's; name the item otherwise", item.input)
        if key in seen:
            raise InputError(
                f"two items would write {name}.usda: {seen[key]} and {item.input}; "
                "give one another name (a manifest's 'name' field)"
            )
        seen[key] = item.input


# ------------------------------------------------------------------ manifests


def read_manifest(path: str | os.PathLike) -> list[BatchItem]:
    """The items a manifest lists; relative paths are relative to the manifest's folder.

    Formats, by extension:

    * ``.json``: a list whose entries are paths or objects
      ``{"input": "shot010.usdc", "bones": 12, "skeleton": true, "name": "shot010_rig"}``,
      or ``{"defaults": {...options...}, "items": [...]}``;
    * ``.csv``: a header row with an ``input`` column and any of ``name`` and
      the option columns (``bones``, ``max_influences``, ``iterations``,
      ``tolerance``, ``seed``, ``skeleton``, ``mesh``, ``rest_frame``, ``fps``);
      an empty cell keeps the batch-wide value;
    * anything else: one input per line; blank lines and ``#`` comments skipped.

    An entry is given to ``warpskin decompose`` as is: a USD file, or a folder
    or glob of OBJ/PLY/OFF frames (one sequence). A missing input is not an
    error here: its item fails and the batch goes on.

    Raises:
        InputError: unreadable manifest, bad syntax, an unknown option or a
            value of the wrong type (with its line or entry number).
    """
    manifest = Path(path)
    where = str(manifest)
    try:
        text = manifest.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the manifest: {getattr(exc, 'strerror', None) or exc}", where) from None
    base = manifest.resolve().parent
    suffix = manifest.suffix.lower()
    if suffix == ".json":
        entries = _json_entries(text, where)
    elif suffix == ".csv":
        entries = _csv_entries(text, where)
    else:
        entries = [
            (f"line {n}", {"input": line.strip()})
            for n, line in enumerate(text.splitlines(), 1)
            if line.strip() and not line.lstrip().startswith("#")
        ]
    items = []
    for label, raw in entries:
        raw = dict(raw)
        source = raw.pop("input", None)
        # Several takes of one character: a JSON list, or paths joined by ';' in text and CSV.
        takes = source if isinstance(source, list) else str(source or "").split(TAKE_SEPARATOR)
        takes = [t.strip() for t in takes if isinstance(t, str) and t.strip()]
        if not takes or (isinstance(source, list) and len(takes) != len(source)):
            raise InputError(f"{label}: no input", where)
        name = raw.pop("name", None)
        if name is not None and not isinstance(name, str):
            raise InputError(f"{label}: 'name' must be text", where)
        options = parse_options(raw, f"{label}", where)
        full = [os.path.normpath(t if os.path.isabs(t) else str(base / t)) for t in map(os.path.expanduser, takes)]
        paths = full[0] if len(full) == 1 else tuple(full)
        items.append(BatchItem(input=paths, name=name or default_name(full[0]), options=options))
    if not items:
        raise InputError("the manifest lists no inputs", where)
    return items


def _json_entries(text: str, where: str) -> list[tuple[str, dict]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg} at line {exc.lineno}", where) from None
    defaults: dict = {}
    if isinstance(data, dict):
        unknown = set(data) - {"items", "defaults"}
        if "items" not in data or unknown:
            raise InputError("a JSON manifest is a list of inputs, or an object with 'items' (and 'defaults')", where)
        defaults = data.get("defaults") or {}
        if not isinstance(defaults, dict):
            raise InputError("'defaults' must be an object of options", where)
        data = data["items"]
    if not isinstance(data, list):
        raise InputError("a JSON manifest is a list of inputs, or an object with 'items' (and 'defaults')", where)
    entries = []
    for n, entry in enumerate(data, 1):
        if isinstance(entry, str):
            entry = {"input": entry}
        if not isinstance(entry, dict):
            raise InputError(f"entry {n}: expected a path or an object with 'input'", where)
        entries.append((f"entry {n}", {**defaults, **entry}))
    return entries


def _csv_entries(text: str, where: str) -> list[tuple[str, dict]]:
    reader = csv.DictReader(io.StringIO(text))
    fields = [f.strip() for f in (reader.fieldnames or [])]
    if "input" not in fields:
        raise InputError("a CSV manifest needs a header row with an 'input' column", where)
    entries = []
    for n, row in enumerate(reader, 2):
        if None in row:
            raise InputError(f"line {n}: more cells than columns", where)
        cells = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
        if not any(cells.values()):
            continue
        entries.append((f"line {n}", {k: v for k, v in cells.items() if v != ""}))
    return entries


def parse_options(raw: dict, label: str = "options", where: str | None = None) -> dict:
    """Check and convert per-item options (JSON values or CSV text); ``-`` in keys reads as ``_``.

    Returns:
        ``{option: value}`` with the types of :data:`OPTION_TYPES`; ``None`` values dropped.

    Raises:
        InputError: an unknown option or a value of the wrong type.
    """
    options = {}
    for key, value in raw.items():
        name = str(key).strip().replace("-", "_")
        if name not in OPTION_TYPES:
            known = ", ".join(("input", "name", *OPTION_TYPES))
            raise InputError(f"{label}: unknown option {key!r} (known: {known})", where)
        if value is None:
            continue
        options[name] = _convert(name, value, label, where)
    return options


def _convert(name: str, value, label: str, where: str | None):
    kind = OPTION_TYPES[name]
    bad = InputError(f"{label}: {name} must be {'true/false' if kind is bool else kind.__name__}, got {value!r}", where)
    if isinstance(value, str):
        text = value.strip()
        if kind is str:
            return text
        if kind is bool:
            if text.lower() in _TRUE:
                return True
            if text.lower() in _FALSE:
                return False
            raise bad
        try:
            return kind(text)
        except ValueError:
            raise bad from None
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise bad
    if isinstance(value, bool) or kind is str:
        raise bad
    if kind is int and isinstance(value, int):
        return value
    if kind is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if kind is float and isinstance(value, (int, float)):
        return float(value)
    raise bad
