"""The LeRobot dataset format (v3.0, as lerobot 0.4.x reads it), written with pyarrow alone.

A dataset is a folder::

    meta/info.json                         features, fps, counts, path templates
    meta/stats.json                        per feature: min max mean std count q01..q99
    meta/tasks.parquet                     task text (the index) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, its rows in
                                           the data files, its tasks, its own stats
    data/chunk-000/file-NNN.parquet        one row per frame

A vector feature is a fixed-size list of float32; an image is a struct of PNG bytes and
a name (Hugging Face ``datasets``' Image); ``timestamp`` is float32 seconds from the
episode's start; ``frame_index``, ``episode_index``, ``index`` and ``task_index`` are
int64. Image statistics are per channel, on values scaled to [0, 1], shaped (3, 1, 1).
This writer puts each episode in a data file of its own (up to 1000 files a chunk).

No torch, no lerobot and no pandas: a lab can make datasets on the machine that records
them. ``LeRobotDataset`` reads them (the LeRobot judge in ``tests/lerobot``).
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

CODEBASE_VERSION = "v3.0"
CHUNK_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
INDEX_FEATURES = ("frame_index", "episode_index", "index", "task_index")


def png(image: npt.NDArray[np.uint8]) -> bytes:
    """An (H, W, 3) uint8 RGB image as a PNG file's bytes (8-bit truecolour, no filter)."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"an image must be (H, W, 3) uint8, not {image.shape} {image.dtype}")
    h, w = image.shape[:2]
    rows = np.hstack([np.zeros((h, 1), np.uint8), image.reshape(h, w * 3)])

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(rows.tobytes(), 6))
        + chunk(b"IEND", b"")
    )


@dataclass(frozen=True, slots=True)
class Feature:
    """One column of the dataset, as ``meta/info.json`` describes it."""

    key: str
    dtype: str
    shape: tuple[int, ...]
    names: tuple[str, ...] | None

    @classmethod
    def vector(cls, key: str, names: Sequence[str]) -> Feature:
        """A float32 vector with a name per element."""
        return cls(key, "float32", (len(names),), tuple(names))

    @classmethod
    def image(cls, key: str, size: tuple[int, int]) -> Feature:
        """An RGB image (height, width), stored as PNG in the data files."""
        return cls(key, "image", (size[0], size[1], 3), ("height", "width", "channels"))

    def info(self) -> dict[str, Any]:
        """Its entry in ``info.json``."""
        return {
            "dtype": self.dtype,
            "shape": list(self.shape),
            "names": list(self.names) if self.names is not None else None,
        }


FRAME_FEATURES = (
    Feature("timestamp", "float32", (1,), None),
    *(Feature(k, "int64", (1,), None) for k in INDEX_FEATURES),
)


def stats_of(values: npt.NDArray[Any], image: bool = False) -> dict[str, npt.NDArray[Any]]:
    """LeRobot's statistics of one feature over frames (axis 0); images per channel in [0, 1]."""
    if image:
        x = values.astype(np.float64) / 255.0  # (N, H, W, 3) -> per channel
        flat = x.reshape(-1, 3)
        keep: tuple[int, ...] = (3, 1, 1)
    else:
        flat = values.reshape(len(values), -1).astype(np.float64)
        keep = (flat.shape[1],)
    out: dict[str, npt.NDArray[Any]] = {
        "min": flat.min(0).reshape(keep),
        "max": flat.max(0).reshape(keep),
        "mean": flat.mean(0).reshape(keep),
        "std": flat.std(0).reshape(keep),
        "count": np.array([len(values)]),
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(flat, q, axis=0).reshape(keep)
    if not image and np.issubdtype(values.dtype, np.integer):
        out["min"], out["max"] = out["min"].astype(np.int64), out["max"].astype(np.int64)
    return out


def merge_stats(parts: Sequence[dict[str, npt.NDArray[Any]]]) -> dict[str, npt.NDArray[Any]]:
    """The statistics of the union of several episodes' (count-weighted, exact for mean/std)."""
    counts = np.array([float(p["count"][0]) for p in parts])
    total = counts.sum()
    w = (counts / total).reshape((-1,) + (1,) * parts[0]["mean"].ndim)
    means = np.stack([p["mean"] for p in parts])
    mean = (w * means).sum(0)
    var = (w * (np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2)).sum(0)
    out: dict[str, npt.NDArray[Any]] = {
        "min": np.stack([p["min"] for p in parts]).min(0),
        "max": np.stack([p["max"] for p in parts]).max(0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([int(total)]),
    }
    for key in (f"q{round(q * 100):02d}" for q in QUANTILES):
        out[key] = (w * np.stack([p[key] for p in parts])).sum(0)  # as LeRobot: weighted
    return out


def _plain(stats: Mapping[str, npt.NDArray[Any]]) -> dict[str, Any]:
    return {k: v.tolist() for k, v in stats.items()}


@dataclass
class _Episode:
    index: int
    length: int
    task: str
    start: int
    file: tuple[int, int]
    stats: dict[str, dict[str, npt.NDArray[Any]]] = field(default_factory=dict)


class DatasetWriter:
    """Write a LeRobot v3.0 dataset, one episode at a time; :meth:`finish` writes the meta."""

    def __init__(
        self,
        root: str | Path,
        *,
        fps: int,
        features: Sequence[Feature],
        robot_type: str,
        extra: Mapping[str, Any] | None = None,
    ) -> None:
        """A new dataset in ``root``, which must not exist.

        Raises:
            FileExistsError: ``root`` exists.
            ImportError: pyarrow is not installed.
        """
        import pyarrow  # noqa: F401, PLC0415 - fail here, before any file is made

        self.root = Path(root)
        if self.root.exists():
            raise FileExistsError(str(self.root))
        self.fps = fps
        self.features = list(features)
        self.robot_type = robot_type
        self.extra = dict(extra or {})
        self.episodes: list[_Episode] = []
        self.tasks: dict[str, int] = {}
        self.frames = 0
        (self.root / "meta").mkdir(parents=True)

    def add_episode(
        self, columns: Mapping[str, Any], *, task: str, times: npt.NDArray[np.float64]
    ) -> None:
        """One episode: a value per frame for every feature, and each frame's time (s).

        Raises:
            ValueError: a feature is missing, has the wrong shape, or lengths differ.
        """
        import pyarrow as pa  # noqa: PLC0415
        import pyarrow.parquet as pq  # noqa: PLC0415

        n = len(times)
        if n == 0:
            raise ValueError("an episode needs at least one frame")
        index = len(self.episodes)
        task_index = self.tasks.setdefault(task, len(self.tasks))
        arrays: dict[str, pa.Array] = {}
        stats: dict[str, dict[str, npt.NDArray[Any]]] = {}
        for f in self.features:
            if f.key not in columns:
                raise ValueError(f"episode {index}: no values for {f.key}")
            if f.dtype == "image":
                images = list(columns[f.key])
                if len(images) != n or any(i.shape != f.shape for i in images):
                    raise ValueError(f"episode {index}: {f.key} needs {n} images of {f.shape}")
                arrays[f.key] = pa.array(
                    [
                        {"bytes": png(img), "path": f"frame-{i:06d}.png"}
                        for i, img in enumerate(images)
                    ],
                    type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
                )
                stats[f.key] = stats_of(np.stack(images[:: max(1, n // 100)]), image=True)
                continue
            values = np.asarray(columns[f.key], dtype=np.float32)
            if values.shape != (n, *f.shape):
                raise ValueError(f"episode {index}: {f.key} is {values.shape}, not {(n, *f.shape)}")
            arrays[f.key] = pa.FixedSizeListArray.from_arrays(
                pa.array(values.reshape(-1), pa.float32()), f.shape[0]
            )
            stats[f.key] = stats_of(values)
        timestamps = np.asarray(times, dtype=np.float32)
        frame_index = np.arange(n, dtype=np.int64)
        extras: dict[str, npt.NDArray[Any]] = {
            "timestamp": timestamps,
            "frame_index": frame_index,
            "episode_index": np.full(n, index, np.int64),
            "index": self.frames + frame_index,
            "task_index": np.full(n, task_index, np.int64),
        }
        for key, column in extras.items():
            arrays[key] = pa.array(column)
            stats[key] = stats_of(column[:, None])
        file = (index // CHUNK_SIZE, index % CHUNK_SIZE)
        path = self.root / DATA_PATH.format(chunk_index=file[0], file_index=file[1])
        path.parent.mkdir(parents=True, exist_ok=True)
        table = pa.table(arrays).replace_schema_metadata(
            {"huggingface": json.dumps({"info": {"features": self._hf_features()}})}
        )
        pq.write_table(table, path)
        self.episodes.append(_Episode(index, n, task, self.frames, file, stats))
        self.frames += n

    def _hf_features(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in (*self.features, *FRAME_FEATURES):
            if f.dtype == "image":
                out[f.key] = {"_type": "Image"}
            elif f.key in ("timestamp", *INDEX_FEATURES):
                out[f.key] = {"dtype": f.dtype, "_type": "Value"}
            else:
                out[f.key] = {
                    "feature": {"dtype": f.dtype, "_type": "Value"},
                    "length": f.shape[0],
                    "_type": "List",
                }
        return out

    def finish(self) -> Path:
        """Write the meta files; returns the dataset's folder.

        Raises:
            ValueError: no episode was added.
        """
        import pyarrow as pa  # noqa: PLC0415
        import pyarrow.parquet as pq  # noqa: PLC0415

        if not self.episodes:
            raise ValueError("a dataset needs at least one episode")
        meta = self.root / "meta"
        rows: list[dict[str, Any]] = []
        for e in self.episodes:
            row: dict[str, Any] = {
                "episode_index": e.index,
                "tasks": [e.task],
                "length": e.length,
                "data/chunk_index": e.file[0],
                "data/file_index": e.file[1],
                "dataset_from_index": e.start,
                "dataset_to_index": e.start + e.length,
            }
            for key, st in e.stats.items():
                for name, value in st.items():
                    row[f"stats/{key}/{name}"] = value.tolist()
            row["meta/episodes/chunk_index"] = 0
            row["meta/episodes/file_index"] = 0
            rows.append(row)
        (meta / "episodes" / "chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(rows), self.root / EPISODES_PATH)
        self._write_tasks(pa, pq)
        keys = [f.key for f in (*self.features, *FRAME_FEATURES)]
        stats = {k: _plain(merge_stats([e.stats[k] for e in self.episodes])) for k in keys}
        (meta / "stats.json").write_text(json.dumps(stats, indent=4))
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": len(self.episodes),
            "total_frames": self.frames,
            "total_tasks": len(self.tasks),
            "chunks_size": CHUNK_SIZE,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": {f.key: f.info() for f in (*self.features, *FRAME_FEATURES)},
            **self.extra,
        }
        (meta / "info.json").write_text(json.dumps(info, indent=4))
        return self.root

    def _write_tasks(self, pa: Any, pq: Any) -> None:
        """``meta/tasks.parquet``: the task text is the (pandas) index, as LeRobot reads it."""
        ordered = sorted(self.tasks.items(), key=lambda kv: kv[1])
        pandas_meta = {
            "index_columns": ["__index_level_0__"],
            "column_indexes": [
                {
                    "name": None,
                    "field_name": None,
                    "pandas_type": "unicode",
                    "numpy_type": "object",
                    "metadata": {"encoding": "UTF-8"},
                }
            ],
            "columns": [
                {
                    "name": "task_index",
                    "field_name": "task_index",
                    "pandas_type": "int64",
                    "numpy_type": "int64",
                    "metadata": None,
                },
                {
                    "name": None,
                    "field_name": "__index_level_0__",
                    "pandas_type": "unicode",
                    "numpy_type": "object",
                    "metadata": None,
                },
            ],
            "attributes": {},
            "creator": {"library": "pyarrow", "version": pa.__version__},
            "pandas_version": "2.2.0",
        }
        table = pa.table(
            {
                "task_index": pa.array([i for _, i in ordered], pa.int64()),
                "__index_level_0__": pa.array([t for t, _ in ordered], pa.large_string()),
            }
        ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
        pq.write_table(table, self.root / "meta" / "tasks.parquet")
