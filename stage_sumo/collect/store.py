"""The dataset directory on disk: atomic episode files, an always-valid manifest, resume bookkeeping.

Invariants that make collection safe to interrupt:
- an episode file appears only complete (written to a hidden temp file, then `os.replace`);
- the manifest is rewritten (temp + replace) after every episode, so a killed run
  leaves a valid manifest of the episodes it finished;
- every episode file also carries its manifest entry in its Parquet metadata, so
  a file that was renamed into place just before a kill is adopted on resume;
- every manifest entry records its file's size and SHA-256 (`bytes`, `sha256`); a resume verifies
  them, so a file damaged after it was written is re-collected, not trusted;
- nothing is deleted or replaced unless the user asked for `--overwrite` (a damaged file is
  renamed aside to `<name>.damaged`, never deleted).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from stage_sumo import __version__
from stage_sumo.observations.spec import history_range_of, observation_spec_version_of
from stage_sumo.collect.format import EPISODE_ID_RE, EPISODE_METADATA_KEY, FORMAT, FORMAT_VERSION, FUTURE_STEPS, target_spec
from stage_sumo.errors import UserError
from stage_sumo.files import TEMP_MARK, atomic_write

MANIFEST = "manifest.json"
EPISODES_DIR = "episodes"
LOCK_FILE = ".collect.lock"
DAMAGED_SUFFIX = ".damaged"


def check_output_dir(out: Path) -> None:
    """Refuse an --out that cannot hold a dataset, before anything is written (one-line errors)."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file, not a directory: give a new or existing dataset directory")
    probe_dir = out if out.is_dir() else _nearest_existing_parent(out)
    if probe_dir is None or not probe_dir.is_dir():
        raise UserError(f"--out {out}: no existing parent directory to create it in")
    if not _writable(probe_dir):
        raise UserError(f"--out {out}: directory {probe_dir} is not writable; choose a directory you can write to")
    if out.is_dir():
        manifest = out / MANIFEST
        if manifest.exists():
            read_manifest(manifest)  # validates
        else:
            other = [p.name for p in out.iterdir() if p.name not in (EPISODES_DIR, LOCK_FILE)]
            if other:
                raise UserError(f"--out {out} is not empty and holds no {MANIFEST} (found '{sorted(other)[0]}'): "
                                "use a new or empty directory")


def _nearest_existing_parent(path: Path) -> Path | None:
    for parent in [path, *path.absolute().parents]:
        if parent.exists():
            return parent
    return None


def _writable(directory: Path) -> bool:
    """Really try (os.access says yes to root even on read-only file systems)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".stage-sumo-probe-", dir=directory)
    except OSError:
        return False
    os.close(fd)
    os.unlink(name)
    return True


def existing_observation_spec(out: Path) -> dict | None:
    """The observation spec of the dataset already in `out`, or None (no dataset there yet)."""
    path = Path(out) / MANIFEST
    return read_manifest(path).get("observation_spec") if path.is_file() else None


def read_manifest(path: Path) -> dict:
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise UserError(f"{path}: not a readable manifest ({str(err).splitlines()[0]}); use another --out or --overwrite") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise UserError(f"{path}: not a {FORMAT} manifest; use another --out or --overwrite")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise UserError(f"{path}: dataset format version {manifest.get('format_version')!r}, this stage-sumo writes "
                        f"version {FORMAT_VERSION}; use another --out or --overwrite")
    if not isinstance(manifest.get("episodes"), list):
        raise UserError(f"{path}: key 'episodes' must be a list; use another --out or --overwrite")
    return manifest


def episode_file_bytes(table) -> bytes:
    """The episode file's bytes: zstd; dictionary pages and statistics only for the scalar columns (for the
    observation lists they cost more time than they save: a 400-step episode writes in ~0.07 s instead of
    ~0.12 s, ~20% larger). Encoded where the episode was driven (a worker), written by the caller."""
    scalars = [f.name for f in table.schema if not pa.types.is_fixed_size_list(f.type)]
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", use_dictionary=strings, write_statistics=scalars)
    return sink.getvalue().to_pybytes()


def write_episode_bytes(out: Path, relative_file: str, data: bytes) -> None:
    """Put an encoded episode file in place atomically."""
    atomic_write(out / relative_file, lambda tmp: tmp.write_bytes(data))


def episode_entry_from_file(path: Path) -> dict | None:
    """The manifest entry stored in an episode file's metadata (None if it has none or is unreadable)."""
    try:
        meta = pq.read_schema(path).metadata or {}
        entry = json.loads(meta[EPISODE_METADATA_KEY])
    except Exception:
        return None
    return entry if isinstance(entry, dict) and entry.get("episode_id") == path.stem else None


def file_stamp(path: Path) -> dict:
    """What a manifest entry records of its file, to verify it on resume: size in bytes and SHA-256."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return {"bytes": path.stat().st_size, "sha256": digest.hexdigest()}


def _readable_episode(path: Path) -> bool:
    """A file from before checksums were recorded: trusted only if all its data decodes."""
    try:
        pq.read_table(path)
    except Exception:  # pyarrow raises OSError / ArrowException subclasses for damaged pages  # noqa: BLE001
        return False
    return True


class DatasetStore:
    """An open dataset directory: its entries by episode id, and the manifest written after each change."""

    def __init__(self, out: Path, observation_spec: dict, step_length_s: float, overwrite: bool = False):
        self.out = Path(out)
        self.observation_spec = observation_spec
        self.observation_spec_version = observation_spec_version_of(observation_spec)
        """The manifest's, when this store extends an existing dataset (kept through every rewrite)."""
        self.step_length_s = step_length_s
        self.notes: list[str] = []
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = _lock_directory(self.out)
        self.entries: dict[str, dict] = {}
        try:
            if overwrite:
                self._clear()
            (self.out / EPISODES_DIR).mkdir(parents=True, exist_ok=True)
            manifest = self.out / MANIFEST
            if manifest.exists():
                self._load(read_manifest(manifest))
            self._remove_temp_files()
            self._adopt_orphans()
            self.write_manifest()
        except BaseException:
            self.close()
            raise

    def _clear(self) -> None:
        """--overwrite: remove this dataset's manifest and episode files (and nothing else)."""
        (self.out / MANIFEST).unlink(missing_ok=True)
        episodes = self.out / EPISODES_DIR
        if episodes.is_dir():
            for p in episodes.iterdir():
                if p.suffix == ".parquet" or TEMP_MARK in p.name:
                    p.unlink()

    def _load(self, manifest: dict) -> None:
        where = self.out / MANIFEST
        if manifest.get("step_length_s") != self.step_length_s:
            raise UserError(f"{where}: collected with step_length_s={manifest.get('step_length_s')}, "
                            f"now {self.step_length_s}; use another --out or --overwrite")
        if not same_observations(manifest.get("observation_spec", {}), self.observation_spec):
            raise UserError(f"{where}: collected with other observation shapes or history range; "
                            "use another --out or --overwrite")
        self.observation_spec_version = manifest.get("observation_spec_version", self.observation_spec_version)
        for entry in manifest["episodes"]:
            if not isinstance(entry, dict) or "episode_id" not in entry:
                raise UserError(f"{where}: an episode entry has no episode_id; use another --out or --overwrite")
            path = self.out / entry.get("file", "")
            if not path.is_file():
                self.notes.append(f"{entry['episode_id']}: listed in the manifest but its file is missing; "
                                  "it will be collected again if this command asks for it")
            elif self._verified(entry, path):
                self.entries[entry["episode_id"]] = entry

    def _verified(self, entry: dict, path: Path) -> bool:
        """The file is the one the entry describes (size, then SHA-256); a damaged one is moved aside and noted.

        Entries written before checksums existed are checked by decoding the file, then stamped.
        """
        if "sha256" in entry:
            intact = path.stat().st_size == entry.get("bytes") and file_stamp(path)["sha256"] == entry["sha256"]
        else:
            intact = _readable_episode(path)
            if intact:
                entry.update(file_stamp(path))
        if not intact:
            aside = path.with_name(path.name + DAMAGED_SUFFIX)
            os.replace(path, aside)
            self.notes.append(f"{entry['episode_id']}: {path} is damaged (its size or checksum differs from the "
                              f"manifest); moved to {aside.name}, it will be collected again if this command asks for it")
        return intact

    def _remove_temp_files(self) -> None:
        """Temp files of an interrupted run are incomplete by construction."""
        for p in (self.out / EPISODES_DIR).iterdir():
            if TEMP_MARK in p.name:
                p.unlink()
        for p in self.out.iterdir():
            if TEMP_MARK in p.name:
                p.unlink()

    def _adopt_orphans(self) -> None:
        """Complete episode files that a kill kept out of the manifest."""
        for p in sorted((self.out / EPISODES_DIR).glob("*.parquet")):
            if p.stem in self.entries or not EPISODE_ID_RE.match(p.stem):
                continue
            entry = episode_entry_from_file(p)
            if entry is None or not _readable_episode(p):
                self.notes.append(f"{p}: not a complete stage-sumo episode file; left alone")
                continue
            self.entries[entry["episode_id"]] = {**entry, **file_stamp(p)}

    def get(self, episode_id: str) -> dict | None:
        return self.entries.get(episode_id)

    def add(self, entry: dict) -> dict:
        """Record an episode whose file is in place (stamped with its size and checksum here, in the one process
        that writes the manifest); returns the entry as the manifest holds it."""
        entry = {**entry, **file_stamp(self.out / entry["file"])}
        self.entries[entry["episode_id"]] = entry
        self.write_manifest()
        return entry

    def manifest(self) -> dict:
        episodes = sorted(self.entries.values(), key=lambda e: (e["scenario"], e["driver"], e.get("base_seed", 0),
                                                                 e.get("index", 0), e["episode_id"]))
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "project_version": __version__,
            "step_length_s": self.step_length_s,
            "future_steps": FUTURE_STEPS,
            "observation_spec": self.observation_spec,
            "observation_spec_version": self.observation_spec_version,
            "target_spec": target_spec(),
            "scenarios": sorted({e["scenario"] for e in episodes}),
            "drivers": sorted({e["driver"] for e in episodes}),
            "seeds": sorted({int(e["seed"]) for e in episodes}),
            "counts": {
                "episodes": len(episodes),
                "steps": int(sum(e["steps"] for e in episodes)),
                "outcomes": dict(sorted(Counter(e["outcome"] for e in episodes).items())),
            },
            "episodes": episodes,
        }

    def write_manifest(self) -> None:
        text = json.dumps(_json_safe(self.manifest()), indent=1, allow_nan=False) + "\n"
        atomic_write(self.out / MANIFEST, lambda tmp: tmp.write_text(text, encoding="utf-8"))

    def close(self) -> None:
        """Release the dataset: remove the lock file (while still holding the lock), then unlock."""
        if self._lock is None:
            return
        (self.out / LOCK_FILE).unlink(missing_ok=True)
        self._lock.close()
        self._lock = None

    def warn(self, stream=sys.stderr) -> None:
        for note in self.notes:
            print(f"stage-sumo collect: note: {note}", file=stream)


def _lock_directory(out: Path):
    """Hold an exclusive lock on the dataset for as long as this process collects into it.

    Two collections writing one manifest would lose each other's entries; the second one is
    refused instead. `DatasetStore.close` removes the lock file (a kill leaves it, harmlessly:
    the lock itself goes away with the process). Because the holder unlinks the file, a lock
    taken on a file that is no longer the one at LOCK_FILE is stale and is taken again.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no protection, as before
        return open(out / LOCK_FILE, "a")
    while True:
        handle = open(out / LOCK_FILE, "a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            raise UserError(f"--out {out}: another `stage-sumo collect` is writing to it; wait for it or use "
                            "another --out") from None
        try:
            if os.stat(out / LOCK_FILE).st_ino == os.fstat(handle.fileno()).st_ino:
                return handle
        except FileNotFoundError:
            pass
        handle.close()  # the previous holder removed the file between our open and our lock


def same_observations(a: dict, b: dict) -> bool:
    """Two observation specs store the same columns with the same shapes (what makes episodes readable
    together) and the same history range (what makes them mean the same)."""
    if _shapes(a) != _shapes(b):
        return False
    return "history" not in a or "history" not in b or history_range_of(a) == history_range_of(b)


def _shapes(spec: dict) -> dict:
    return {name: (e.get("column"), list(e.get("shape", []))) for name, e in spec.items() if isinstance(e, dict)}


def _json_safe(value):
    """NaN/inf become null: JSON has neither, and readers must not choke on the manifest."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value
