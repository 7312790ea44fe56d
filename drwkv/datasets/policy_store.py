"""The committed behaviour policies' actors, stored compactly: one pack per environment family.

``<policy dir>/actors/<family>.npz`` (``dclaw``, ``hopper``, ...: a name's first word) holds every actor of
that family. It is an ordinary ``.npz`` (``numpy.load`` reads it) whose ``index`` entry lists, per actor,
its arrays' shapes and how they are stored; each array is kept exactly (the weights' float32 bits), as
four byte planes, so that deflate finds the runs in the sign and exponent bytes:

- an actor whose weights equal another's is stored once (``same_as``): a level is one of its snapshots;
- the snapshots of one run (names that differ only in their trailing step count, ``hopper-medium-snapshot-
  00010000``, ``-00020000``, ...) are stored as the XOR of their bits with the previous snapshot's (``base``):
  neighbouring snapshots share most high bits, and the XOR turns those into zeros.

A loose ``<policy dir>/<name>.npz`` (``SquashedGaussianActor.save``'s file) is read first, so that a policy
folder of single files (``--policy-dir``) works as well. Writes go to the pack.
"""
from __future__ import annotations

import functools
import io
import json
import os
import re
import zipfile
from pathlib import Path

import numpy as np

from drwkv.datasets.sac_actor import SquashedGaussianActor

PACK_FOLDER = "actors"
_SERIES = re.compile(r"^(?P<series>.+)-(?P<step>\d+)$")
_FIXED_TIME = (1980, 1, 1, 0, 0, 0)  # zip entries' time: a pack's bytes depend on its actors only


def default_policy_dir() -> Path:
    from drwkv.datasets.registry import POLICY_DIR

    return POLICY_DIR


def family(name: str) -> str:
    """The pack a policy name belongs to: its first word ('hopper-medium' -> 'hopper')."""
    return name.split("-")[0]


def pack_path(name: str, policy_dir: Path | None = None) -> Path:
    """The pack file that holds (or would hold) the actor ``name``."""
    return Path(policy_dir or default_policy_dir()) / PACK_FOLDER / f"{family(name)}.npz"


def loose_path(name: str, policy_dir: Path | None = None) -> Path:
    return Path(policy_dir or default_policy_dir()) / f"{name}.npz"


# --- reading ------------------------------------------------------------------------------------------
def _from_planes(planes: np.ndarray, shape: list[int]) -> np.ndarray:
    return np.ascontiguousarray(planes.T).view(np.uint32).reshape(shape)


def _decode(data, index: dict) -> dict[str, dict[str, np.ndarray]]:
    """Every actor's arrays as uint32 bits, bases before the snapshots that XOR against them."""
    bits: dict[str, dict[str, np.ndarray]] = {}

    def arrays(name: str) -> dict[str, np.ndarray]:
        if name not in bits:
            entry = index[name]
            if entry.get("same_as"):
                bits[name] = arrays(entry["same_as"])
            else:
                base = arrays(entry["base"]) if entry.get("base") else None
                bits[name] = {key: _from_planes(data[f"{name}/{key}"], shape) ^ (0 if base is None else base[key])
                              for key, shape in entry["shapes"].items()}
        return bits[name]

    for name in index:
        arrays(name)
    return bits


@functools.lru_cache(maxsize=8)
def _read_pack(path: str, inode: int, mtime_ns: int, size: int) -> dict[str, dict[str, np.ndarray]]:
    with np.load(path, allow_pickle=False) as data:
        index = json.loads(str(data["index"]))
        return _decode(data, index)


def _pack(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """A pack's actors as {name: {array key: uint32 bits}} (read once per version of the file)."""
    if not path.is_file():
        return {}
    stat = path.stat()
    try:
        return _read_pack(str(path), stat.st_ino, stat.st_mtime_ns, stat.st_size)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as error:
        raise ValueError(f"policy pack {str(path)!r} is unreadable ({error})") from None


def _actor(bits: dict[str, np.ndarray]) -> SquashedGaussianActor:
    return SquashedGaussianActor.from_arrays({key: value.view(np.float32) for key, value in bits.items()})


def has_actor(name: str, policy_dir: Path | None = None) -> bool:
    return loose_path(name, policy_dir).is_file() or name in _pack(pack_path(name, policy_dir))


def load_actor(name: str, policy_dir: Path | None = None) -> SquashedGaussianActor:
    """The actor of policy ``name``: its loose file if there is one, else its pack's entry."""
    loose = loose_path(name, policy_dir)
    if loose.is_file():
        return SquashedGaussianActor.load(loose)
    pack = _pack(pack_path(name, policy_dir))
    if name not in pack:
        raise FileNotFoundError(f"no actor {name!r} in {policy_dir or default_policy_dir()} "
                                f"(neither {loose.name} nor an entry of {PACK_FOLDER}/{family(name)}.npz)")
    return _actor(pack[name])


def actor_names(policy_dir: Path | None = None) -> list[str]:
    """Every policy with an actor in ``policy_dir``, loose or packed."""
    folder = Path(policy_dir or default_policy_dir())
    names = {path.stem for path in folder.glob("*.npz")}
    for path in (folder / PACK_FOLDER).glob("*.npz"):
        names.update(_pack(path))
    return sorted(names)


# --- writing ------------------------------------------------------------------------------------------
def _bits(actor: SquashedGaussianActor) -> dict[str, np.ndarray]:
    return {key: np.ascontiguousarray(value, dtype=np.float32).view(np.uint32)
            for key, value in actor.arrays().items()}


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(a[k].shape == b[k].shape and np.array_equal(a[k], b[k]) for k in a)


def _series_key(name: str) -> tuple[int, str, int]:
    """Snapshots first, by series and step (so that a level identical to one is stored as its alias)."""
    match = _SERIES.match(name)
    return (0, match["series"], int(match["step"])) if match else (1, name, 0)


def _layout(actors: dict[str, dict[str, np.ndarray]]) -> dict[str, dict]:
    """Each actor's storage: ``same_as`` an earlier identical one, else XOR ``base`` (the previous snapshot of
    its series, when shapes agree), else alone."""
    index: dict[str, dict] = {}
    stored: list[str] = []
    previous: dict[str, str] = {}  # series -> its latest actor
    for name in sorted(actors, key=_series_key):
        bits = actors[name]
        series = _series_key(name)[1]
        twin = next((other for other in stored if _same(actors[other], bits)), None)
        if twin is not None:
            index[name] = {"same_as": twin}
        else:
            base = previous.get(series) if _SERIES.match(name) else None
            if base is not None and any(actors[base].get(k, np.empty(0)).shape != v.shape for k, v in bits.items()):
                base = None
            index[name] = {"base": base, "shapes": {k: list(v.shape) for k, v in bits.items()}}
            stored.append(name)
        previous[series] = name
    return index


def _write_pack(path: Path, actors: dict[str, dict[str, np.ndarray]]) -> None:
    """Writes the pack atomically, with fixed entry times (same actors, same bytes)."""
    index = _layout(actors)
    entries = {"index": np.array(json.dumps(index, sort_keys=True))}
    for name, entry in index.items():
        if "shapes" in entry:
            base = actors[entry["base"]] if entry["base"] else None
            for key, value in sorted(actors[name].items()):
                delta = value if base is None else value ^ base[key]
                entries[f"{name}/{key}"] = np.ascontiguousarray(delta.reshape(-1).view(np.uint8).reshape(-1, 4).T)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_suffix(".tmp.npz")
    with zipfile.ZipFile(temporary, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as archive:
        for key, value in entries.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, value, allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_FIXED_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, buffer.getvalue())
    os.replace(temporary, path)


def save_actors(actors: dict[str, SquashedGaussianActor], policy_dir: Path | None = None,
                remove: tuple[str, ...] = ()) -> None:
    """Adds (or replaces) actors in their packs, and drops the names in ``remove``; a loose file of the same
    name is deleted, so that each policy has one actor file."""
    touched: dict[Path, dict[str, dict[str, np.ndarray]]] = {}
    for name in (*actors, *remove):
        path = pack_path(name, policy_dir)
        touched.setdefault(path, dict(_pack(path)))
    for name in remove:
        touched[pack_path(name, policy_dir)].pop(name, None)
    for name, actor in actors.items():
        touched[pack_path(name, policy_dir)][name] = _bits(actor)
    for path, contents in touched.items():
        if contents:
            _write_pack(path, contents)
        elif path.is_file():
            path.unlink()
    _read_pack.cache_clear()  # a rewrite within one clock tick can keep a pack's size and mtime
    for name in (*actors, *remove):
        loose_path(name, policy_dir).unlink(missing_ok=True)


def save_actor(name: str, actor: SquashedGaussianActor, policy_dir: Path | None = None) -> Path:
    save_actors({name: actor}, policy_dir)
    return pack_path(name, policy_dir)
