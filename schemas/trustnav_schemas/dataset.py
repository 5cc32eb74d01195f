"""The trustnav dataset on disk: manifest, sharded samples, their writer and a verifying reader.

Reliability and planner training read datasets through this module without importing the
simulator; a shard that fails its checks is reported (file and reason) and skipped, never used.

Layout of a dataset directory::

    manifest.json                 format, code version, seeds, config, splits, shards, counts
    scenes/<scene_id>.json        the scene each sample came from (its true distance field)
    shards/shard-<index>.npz      one scene's samples; members "<sample:04d>/<field>.npy"

Every shard appears in the manifest with its split, sample count, size in bytes and sha256.
Frames: world ENU (z up); camera optical (x right, y down, z forward); the planner's ego frame has
its origin at the vehicle at the start, z up and x along the vehicle's heading. Units SI.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trustnav_schemas.geometry import Intrinsics, Pose

logger = logging.getLogger(__name__)

FORMAT_NAME = "trustnav-dataset"
FORMAT_VERSION = 1
MANIFEST_FILE = "manifest.json"
SCENES_DIR = "scenes"
SHARDS_DIR = "shards"
SPLITS = ("train", "val", "test")

#: field -> (dtype, shape); "H", "W" are the image size and "T" the trajectory horizon.
SAMPLE_FIELDS: dict[str, tuple[np.dtype, tuple[int | str, ...]]] = {
    "rgb": (np.dtype(np.uint8), ("H", "W", 3)),  # left camera image
    "depth_stereo": (np.dtype(np.float32), ("H", "W")),  # [m] along the optical axis, NaN invalid
    "depth_true": (np.dtype(np.float32), ("H", "W")),  # [m] ray-cast truth, NaN where nothing hit
    "material": (np.dtype(np.uint8), ("H", "W")),  # material ids, names in manifest material_names
    "teacher": (np.dtype(np.float32), ("H", "W")),  # reliability M in [0, 1], low = unreliable
    "intrinsics": (np.dtype(np.float64), (4,)),  # fx, fy, cx, cy [px] of the left camera
    "T_world_camera": (np.dtype(np.float64), (4, 4)),  # camera optical frame -> world
    "T_world_ego": (np.dtype(np.float64), (4, 4)),  # start pose: ego frame -> world
    "v0": (np.dtype(np.float32), (3,)),  # [m/s] start velocity in the ego frame
    "goal": (np.dtype(np.float32), (3,)),  # [m] goal in the ego frame
    "trajectory": (np.dtype(np.float32), ("T", 3)),  # [m] expert waypoints, ego frame, k * dt_s
    "scene_id": (np.dtype("<U64"), ()),  # scenes/<scene_id>.json
}


class DatasetError(ValueError):
    """A dataset directory, manifest or shard is not what the format says; the message names it."""


@dataclass(frozen=True)
class ShardRecord:
    """One shard as listed in the manifest."""

    file: str  # relative to the dataset directory
    scene_id: str
    scene_index: int
    split: str
    samples: int
    bytes: int
    sha256: str
    dropped: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "file": self.file,
            "scene_id": self.scene_id,
            "scene_index": self.scene_index,
            "split": self.split,
            "samples": self.samples,
            "bytes": self.bytes,
            "sha256": self.sha256,
            "dropped": dict(self.dropped),
        }

    @classmethod
    def from_json(cls, data: object, where: str) -> ShardRecord:
        if not isinstance(data, Mapping):
            raise DatasetError(f"{where}: expected an object, got {type(data).__name__}")
        kinds = {
            "file": str,
            "scene_id": str,
            "scene_index": int,
            "split": str,
            "samples": int,
            "bytes": int,
            "sha256": str,
        }
        for name, kind in kinds.items():
            if name not in data:
                raise DatasetError(f"{where}: missing field '{name}'")
            if not isinstance(data[name], kind) or isinstance(data[name], bool):
                raise DatasetError(f"{where}.{name}: expected {kind.__name__}, got {data[name]!r}")
        if data["split"] not in SPLITS:
            raise DatasetError(f"{where}.split: expected one of {SPLITS}, got {data['split']!r}")
        if data["samples"] < 0 or data["bytes"] < 0:
            raise DatasetError(f"{where}: samples and bytes must be >= 0")
        dropped = data.get("dropped", {})
        if not isinstance(dropped, Mapping) or not all(
            isinstance(v, int) for v in dropped.values()
        ):
            raise DatasetError(
                f"{where}.dropped: expected an object of integer counts, got {dropped!r}"
            )
        return cls(
            data["file"],
            data["scene_id"],
            data["scene_index"],
            data["split"],
            data["samples"],
            data["bytes"],
            data["sha256"],
            dict(dropped),
        )


@dataclass(frozen=True)
class Manifest:
    """The validated parts of manifest.json every reader relies on; ``raw`` keeps the rest
    (code version, seeds, full generation config, counts)."""

    resolution: tuple[int, int]  # (width, height) [px]
    horizon: int  # waypoints per trajectory
    dt_s: float  # [s] between waypoints
    material_names: dict[int, str]
    shards: tuple[ShardRecord, ...]
    raw: dict[str, Any]

    @classmethod
    def from_json(cls, data: object, where: str) -> Manifest:
        if not isinstance(data, Mapping):
            raise DatasetError(f"{where}: expected a JSON object")
        for name in (
            "format",
            "format_version",
            "resolution",
            "horizon",
            "dt_s",
            "material_names",
            "shards",
        ):
            if name not in data:
                raise DatasetError(f"{where}: missing field '{name}'")
        if data["format"] != FORMAT_NAME:
            raise DatasetError(f"{where}.format: expected {FORMAT_NAME!r}, got {data['format']!r}")
        if data["format_version"] != FORMAT_VERSION:
            raise DatasetError(
                f"{where}.format_version: this reader reads version {FORMAT_VERSION}, got {data['format_version']!r}"
            )
        res = data["resolution"]
        if not (
            isinstance(res, list)
            and len(res) == 2
            and all(isinstance(v, int) and v > 0 for v in res)
        ):
            raise DatasetError(
                f"{where}.resolution: expected [width, height] positive integers, got {res!r}"
            )
        horizon = data["horizon"]
        if not isinstance(horizon, int) or horizon < 1:
            raise DatasetError(f"{where}.horizon: expected a positive integer, got {horizon!r}")
        dt_s = data["dt_s"]
        if not isinstance(dt_s, int | float) or not dt_s > 0:
            raise DatasetError(f"{where}.dt_s: expected a number > 0, got {dt_s!r}")
        names = data["material_names"]
        if not isinstance(names, Mapping) or not all(isinstance(v, str) for v in names.values()):
            raise DatasetError(
                f"{where}.material_names: expected an object id -> name, got {names!r}"
            )
        try:
            material_names = {int(k): v for k, v in names.items()}
        except ValueError as error:
            raise DatasetError(
                f"{where}.material_names: keys must be integer ids ({error})"
            ) from None
        if not isinstance(data["shards"], list):
            raise DatasetError(f"{where}.shards: expected a list")
        shards = tuple(
            ShardRecord.from_json(s, f"{where}.shards[{i}]") for i, s in enumerate(data["shards"])
        )
        return cls((res[0], res[1]), horizon, float(dt_s), material_names, shards, dict(data))


@dataclass(frozen=True)
class SkippedShard:
    """A shard the reader refused, and why."""

    file: str
    reason: str


@dataclass
class DatasetSample:
    """One training sample; arrays as in SAMPLE_FIELDS."""

    rgb: np.ndarray
    depth_stereo: np.ndarray
    depth_true: np.ndarray
    material: np.ndarray
    teacher: np.ndarray
    intrinsics: np.ndarray
    T_world_camera: np.ndarray
    T_world_ego: np.ndarray
    v0: np.ndarray
    goal: np.ndarray
    trajectory: np.ndarray
    scene_id: str

    @property
    def start_position(self) -> np.ndarray:
        """[m] (3,) vehicle position at the start, world ENU."""
        return self.T_world_ego[:3, 3].copy()

    @property
    def start_yaw(self) -> float:
        """[rad] vehicle heading at the start (ENU, from +x towards +y)."""
        return float(np.arctan2(self.T_world_ego[1, 0], self.T_world_ego[0, 0]))

    def to_world(self, points_ego: np.ndarray) -> np.ndarray:
        """(N, 3) ego-frame points -> (N, 3) world ENU."""
        p = np.asarray(points_ego, dtype=np.float64)
        return p @ self.T_world_ego[:3, :3].T + self.T_world_ego[:3, 3]

    def camera_geometry(self) -> tuple[Intrinsics, Pose]:
        """The left camera as bus messages carry it: intrinsics at the sample's image size and
        its optical frame in the world."""
        fx, fy, cx, cy = (float(v) for v in self.intrinsics)
        height, width = self.rgb.shape[:2]
        intrinsics = Intrinsics(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)
        return intrinsics, Pose.from_matrix(self.T_world_camera)

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in SAMPLE_FIELDS}


def expected_shape(name: str, resolution: tuple[int, int], horizon: int) -> tuple[int, ...]:
    """Concrete shape of field ``name`` for resolution (width, height) and the given horizon."""
    sizes = {"W": resolution[0], "H": resolution[1], "T": horizon}
    return tuple(sizes[d] if isinstance(d, str) else d for d in SAMPLE_FIELDS[name][1])


def check_sample(
    sample: Mapping[str, Any], resolution: tuple[int, int], horizon: int
) -> dict[str, np.ndarray]:
    """Validate a sample's fields against SAMPLE_FIELDS; returns them as arrays of the exact dtype.

    Raises DatasetError naming the field that is missing, of the wrong shape, or not finite where
    the format requires it (everything except the depth images, whose NaN means invalid)."""
    missing = [name for name in SAMPLE_FIELDS if name not in sample]
    if missing:
        raise DatasetError(f"sample is missing field(s) {missing}")
    out: dict[str, np.ndarray] = {}
    for name, (dtype, _) in SAMPLE_FIELDS.items():
        value = np.asarray(sample[name])
        shape = expected_shape(name, resolution, horizon)
        if value.shape != shape:
            raise DatasetError(f"sample field '{name}': expected shape {shape}, got {value.shape}")
        if dtype.kind == "U":
            if value.dtype.kind != "U" or len(str(value)) > dtype.itemsize // 4:
                raise DatasetError(
                    f"sample field '{name}': expected a string of at most 64 characters"
                )
        elif not np.can_cast(value.dtype, dtype, "same_kind"):
            raise DatasetError(f"sample field '{name}': expected {dtype}, got {value.dtype}")
        value = value.astype(dtype, copy=False)
        if dtype.kind == "f" and not name.startswith("depth") and not np.all(np.isfinite(value)):
            raise DatasetError(f"sample field '{name}': contains NaN or infinity")
        out[name] = value
    return out


def write_shard(
    directory: Path,
    file: str,
    samples: Sequence[Mapping[str, Any]],
    *,
    scene_id: str,
    scene_index: int,
    split: str,
    resolution: tuple[int, int],
    horizon: int,
    compress: bool,
    dropped: Mapping[str, int] | None = None,
) -> ShardRecord:
    """Write ``samples`` to directory/file atomically (temp file + rename) and return its record."""
    if split not in SPLITS:
        raise DatasetError(f"split must be one of {SPLITS}, got {split!r}")
    arrays: dict[str, np.ndarray] = {}
    for i, sample in enumerate(samples):
        try:
            checked = check_sample(sample, resolution, horizon)
        except DatasetError as error:
            raise DatasetError(f"{file}: sample {i}: {error}") from None
        arrays.update({_member(i, name): value for name, value in checked.items()})
    path = directory / file
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as stream:
        (np.savez_compressed if compress else np.savez)(stream, **arrays)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path)
    return ShardRecord(
        file,
        scene_id,
        scene_index,
        split,
        len(samples),
        path.stat().st_size,
        file_sha256(path),
        dict(dropped or {}),
    )


def verify_shard(
    directory: Path, record: ShardRecord, resolution: tuple[int, int], horizon: int, *, full: bool
) -> str | None:
    """Why the shard is unusable, or None when it passes.

    Always checks presence, size and the zip member list; ``full`` also checks the sha256 and
    loads every member to check its dtype and shape."""
    path = directory / record.file
    if not path.is_file():
        return "file is missing"
    size = path.stat().st_size
    if size != record.bytes:
        return f"size {size} bytes differs from the manifest's {record.bytes}"
    if full:
        digest = file_sha256(path)
        if digest != record.sha256:
            return f"sha256 {digest[:12]}… differs from the manifest's {record.sha256[:12]}…"
    expected = {_member(i, name) for i in range(record.samples) for name in SAMPLE_FIELDS}
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            if names != expected:
                missing, extra = sorted(expected - names)[:3], sorted(names - expected)[:3]
                return f"members differ from {record.samples} samples: missing {missing}, unexpected {extra}"
            if full:
                for i in range(record.samples):
                    check_sample(
                        {n: npz[_member(i, n)] for n in SAMPLE_FIELDS}, resolution, horizon
                    )
    except DatasetError as error:
        return str(error)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        return f"unreadable: {type(error).__name__}: {error}"
    return None


def write_manifest(directory: Path, manifest: Mapping[str, Any]) -> None:
    """Write manifest.json atomically, after checking that a reader would accept it."""
    Manifest.from_json(manifest, str(directory / MANIFEST_FILE))
    path = directory / MANIFEST_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    os.replace(tmp, path)


def read_manifest(directory: str | Path) -> Manifest:
    """Parse and validate DIR/manifest.json; raises DatasetError naming the file and field."""
    path = Path(directory) / MANIFEST_FILE
    if not Path(directory).is_dir():
        raise DatasetError(f"{directory}: not a directory")
    if not path.is_file():
        raise DatasetError(f"{path}: missing (not a trustnav dataset directory?)")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None
    return Manifest.from_json(data, str(path))


class TrustnavDataset:
    """The samples of one or more splits of a dataset directory, indexable and iterable.

    Opening verifies every shard of the selected splits (``verify="full"``: sha256 and every
    member's dtype and shape; ``"fast"``: presence, size and member list). A shard that fails is
    logged with its file and reason, listed in ``skipped`` and left out; it is never read.
    """

    def __init__(
        self,
        directory: str | Path,
        split: str | Sequence[str] | None = None,
        *,
        verify: str = "full",
    ) -> None:
        if verify not in ("full", "fast"):
            raise DatasetError(f"verify must be 'full' or 'fast', got {verify!r}")
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        splits = SPLITS if split is None else (split,) if isinstance(split, str) else tuple(split)
        unknown = [s for s in splits if s not in SPLITS]
        if unknown:
            raise DatasetError(f"unknown split(s) {unknown}; known: {SPLITS}")
        self.splits = splits
        self.skipped: list[SkippedShard] = []
        self.shards: list[ShardRecord] = []
        for record in self.manifest.shards:
            if record.split not in splits or record.samples == 0:
                continue
            reason = verify_shard(
                self.directory,
                record,
                self.manifest.resolution,
                self.manifest.horizon,
                full=verify == "full",
            )
            if reason is None:
                self.shards.append(record)
            else:
                logger.warning(
                    "skipping corrupted shard %s: %s", self.directory / record.file, reason
                )
                self.skipped.append(SkippedShard(record.file, reason))
        self._offsets = np.cumsum([0] + [r.samples for r in self.shards])
        self._open: tuple[str, np.lib.npyio.NpzFile] | None = None

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def __getitem__(self, index: int) -> DatasetSample:
        if not -len(self) <= index < len(self):
            raise IndexError(f"sample index {index} out of range for {len(self)} samples")
        index %= len(self)
        shard = int(np.searchsorted(self._offsets, index, side="right")) - 1
        return self.read(self.shards[shard], index - int(self._offsets[shard]))

    def __iter__(self) -> Iterator[DatasetSample]:
        for record in self.shards:
            for i in range(record.samples):
                yield self.read(record, i)

    def read(self, record: ShardRecord, i: int) -> DatasetSample:
        """Sample i of a shard. Raises DatasetError naming the file if it changed since opening."""
        try:
            npz = self._npz(record)
            arrays = {name: npz[_member(i, name)] for name in SAMPLE_FIELDS}
            checked = check_sample(arrays, self.manifest.resolution, self.manifest.horizon)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as error:
            raise DatasetError(f"{self.directory / record.file}: sample {i}: {error}") from None
        return DatasetSample(**{**checked, "scene_id": str(checked["scene_id"])})

    def scene_file(self, scene_id: str) -> Path:
        """Path of the scene JSON a sample came from (load it with trustnav_sim.scene.load_scene)."""
        return self.directory / SCENES_DIR / f"{scene_id}.json"

    def scene_ids(self) -> list[str]:
        return sorted({r.scene_id for r in self.shards})

    def torch(self, transform: Callable[[DatasetSample], Any] | None = None) -> TorchDataset:
        """A map-style torch dataset over these samples (see TorchDataset)."""
        return TorchDataset(self, transform)

    def _npz(self, record: ShardRecord) -> Any:
        # One open shard is kept: samples are mostly read shard by shard.
        if self._open is None or self._open[0] != record.file:
            if self._open is not None:
                self._open[1].close()
            self._open = (record.file, np.load(self.directory / record.file, allow_pickle=False))
        return self._open[1]

    def close(self) -> None:
        if self._open is not None:
            self._open[1].close()
            self._open = None

    def __getstate__(self) -> dict[str, Any]:
        # DataLoader workers pickle the dataset; each reopens its own shard handle.
        state = self.__dict__.copy()
        state["_open"] = None
        return state


def open_dataset(
    directory: str | Path, split: str | Sequence[str] | None = None, *, verify: str = "full"
) -> TrustnavDataset:
    """Open a dataset directory for reading; see TrustnavDataset."""
    return TrustnavDataset(directory, split, verify=verify)


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _member(i: int, name: str) -> str:
    return f"{i:04d}/{name}"


class TorchDataset:
    """Map-style torch view of a TrustnavDataset for torch.utils.data.DataLoader (which needs only
    __len__ and __getitem__); torch is imported on the first item, never at module load. Picklable,
    so DataLoader workers started by spawn get their own shard handles.

    Items are ``transform(sample)`` if a transform is given, else a dict of tensors as stored
    (uint8 rgb (H, W, 3), float depth with NaN kept, ...) plus ``scene_id`` as a str."""

    def __init__(
        self, dataset: TrustnavDataset, transform: Callable[[DatasetSample], Any] | None = None
    ) -> None:
        self.dataset = dataset
        self.transform = transform

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        sample = self.dataset[index]
        if self.transform is not None:
            return self.transform(sample)
        import torch

        item: dict[str, Any] = {
            name: torch.from_numpy(np.ascontiguousarray(value))
            for name, value in sample.as_dict().items()
            if name != "scene_id"
        }
        item["scene_id"] = sample.scene_id
        return item
