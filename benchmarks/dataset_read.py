"""Reading a generated dataset: the BEV codec choice and DataLoader throughput.

    python benchmarks/dataset_read.py [DIR]   (default: generate the default job's first 2 routes)

1. BEV codecs on the dataset's own rasters: zstd-compressed .npy (what priboot stores) against
   a PNG mosaic of the channels (the usual image route), at the levels that matter: bytes per
   frame, encode and decode ms (one core).
2. GeneratedDataset through a torch DataLoader (batch 64, every field), 0 and 2 workers:
   samples/s.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import zstandard
from torch.utils.data import DataLoader

from datagen.dataset import GeneratedDataset, collate_samples
from datagen.generate import run_job
from datagen.job import JobSpec


def _mosaic(r: np.ndarray) -> np.ndarray:
    c, h, w = r.shape
    cols = int(np.ceil(np.sqrt(c)))
    rows = int(np.ceil(c / cols))
    padded = np.zeros((rows * cols, h, w), np.uint8)
    padded[:c] = r
    return padded.reshape(rows, cols, h, w).transpose(0, 2, 1, 3).reshape(rows * h, cols * w)


def _unmosaic(m: np.ndarray, c: int, h: int, w: int) -> np.ndarray:
    rows, cols = m.shape[0] // h, m.shape[1] // w
    return m.reshape(rows, h, cols, w).transpose(0, 2, 1, 3).reshape(rows * cols, h, w)[:c]


def codecs(rasters: list[np.ndarray]) -> None:
    c, h, w = rasters[0].shape
    zc, zd = zstandard.ZstdCompressor(level=3), zstandard.ZstdDecompressor()

    def png(level: int):
        def encode(r: np.ndarray) -> bytes:
            return cv2.imencode(".png", _mosaic(r), [cv2.IMWRITE_PNG_COMPRESSION, level])[1].tobytes()

        return encode

    def png_decode(b: bytes) -> np.ndarray:
        return _unmosaic(cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED), c, h, w)

    cases = {
        "zstd-3 raw (stored)": (lambda r: zc.compress(np.ascontiguousarray(r).data),
                                lambda b: np.frombuffer(zd.decompress(b), np.uint8).reshape(c, h, w)),
        "PNG mosaic, level 1": (png(1), png_decode),
        "PNG mosaic, level 9": (png(9), png_decode),
    }
    for name, (encode, decode) in cases.items():
        t = time.perf_counter()
        blobs = [encode(r) for r in rasters]
        t_enc = (time.perf_counter() - t) / len(rasters)
        t = time.perf_counter()
        back = [decode(b) for b in blobs]
        t_dec = (time.perf_counter() - t) / len(rasters)
        assert all(np.array_equal(a, b) for a, b in zip(rasters, back, strict=True))
        size = np.mean([len(b) for b in blobs])
        print(f"{name:22s} {size / 1e3:5.1f} KB/frame  encode {t_enc * 1e3:.2f} ms  decode {t_dec * 1e3:.2f} ms")


def loader_speed(root: Path) -> None:
    data = GeneratedDataset(root)
    for workers in (0, 2):
        loader = DataLoader(data, batch_size=64, shuffle=True, num_workers=workers, collate_fn=collate_samples)
        t = time.perf_counter()
        n = sum(len(batch["key"]) for batch in loader)
        print(f"DataLoader, {workers} workers: {n / (time.perf_counter() - t):.0f} samples/s ({n} samples, all fields)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", nargs="?", type=Path, default=None)
    args = parser.parse_args()
    tmp = None
    root = args.dir
    if root is None:
        tmp = Path(tempfile.mkdtemp(prefix="priboot-bench-read-"))
        root = tmp / "data"
        default = JobSpec()
        run_job(replace(default, out=str(root), routes=replace(default.routes, count=2)), progress=False)
    try:
        data = GeneratedDataset(root, fields=("bev_default",))
        rasters = [data[i]["bev_default"] for i in range(0, len(data), max(1, len(data) // 300))]
        print(f"{len(rasters)} rasters {rasters[0].shape} from {root}")
        codecs(rasters)
        loader_speed(root)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
