"""One sample of a job, for the web page's gallery: its labels as JSON and its preview as PNG.

Samples are read only from shards the job's manifest lists (complete, immutable files), through
the public shard reader and `tcgen.preview`, so the page shows exactly what `tcgen preview`
draws and what a downloaded shard holds. A shard never changes once listed, so a drawn preview
is kept in a small cache keyed by the shard's sha256 and the scene index.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
from fastapi import APIRouter, Response

from ..preview import draw_sample
from ..sample import Sample
from ..shards import DatasetError, ShardEntry, ShardReader
from .errors import ApiError

PNG_MEDIA_TYPE = "image/png"
CACHED_PREVIEWS = 64  # a gallery page's worth, a few MB
PNG_COMPRESSION = 1  # zlib level; 9 is 17 % smaller but 18 times slower (370 ms at 320x240)

# job id -> (the job's directory, its listed shards, its n); raises ApiError 404 itself
ListedShards = Callable[[str], tuple[Path, list[ShardEntry], int]]


class PreviewCache:
    """The last CACHED_PREVIEWS PNGs drawn, by (shard sha256, scene index); thread-safe."""

    def __init__(self, size: int = CACHED_PREVIEWS) -> None:
        self.size = size
        self._items: OrderedDict[tuple[str, int], bytes] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple[str, int]) -> bytes | None:
        with self._lock:
            png = self._items.get(key)
            if png is not None:
                self._items.move_to_end(key)
            return png

    def put(self, key: tuple[str, int], png: bytes) -> None:
        with self._lock:
            self._items[key] = png
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)


def find_sample(listed: ListedShards, job_id: str, index: int) -> tuple[Path, ShardEntry]:
    """The shard file holding scene `index` of the job, or a 404 saying why there is none."""
    job_dir, entries, n = listed(job_id)
    if not 0 <= index < n:
        raise ApiError(404, f"job {job_id} has samples 0..{n - 1}, not {index}", "index")
    for e in entries:
        if e.scenes[0] <= index <= e.scenes[1]:
            return job_dir / e.name, e
    raise ApiError(404, f"job {job_id}: sample {index} is not in a finished shard yet", "index")


def read(path: Path, index: int) -> Sample:
    try:
        with ShardReader(path) as r:
            return r[index]
    except (DatasetError, KeyError) as e:
        raise ApiError(500, f"{path.name}: {e}") from None


def encode_png(sample: Sample) -> bytes:
    ok, png = cv2.imencode(
        ".png", draw_sample(sample), [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]
    )
    if not ok:
        raise ApiError(500, f"could not encode the preview of sample {sample.scene_index}")
    return png.tobytes()


def router(listed: ListedShards) -> APIRouter:
    """`GET /v1/jobs/{id}/samples/{index}` and `.../preview.png`."""
    api = APIRouter(tags=["samples"])
    cache = PreviewCache()

    @api.get("/v1/jobs/{job_id}/samples/{index}")
    def sample_labels(job_id: str, index: int) -> dict[str, Any]:
        """Every label of one sample (the shard's `/sample` message) and the shard holding it.
        Only samples of finished (listed) shards exist here."""
        path, entry = find_sample(listed, job_id, index)
        return {"shard": entry.name, "labels": read(path, index).labels()}

    @api.get(
        "/v1/jobs/{job_id}/samples/{index}/preview.png",
        response_class=Response,
        responses={200: {"content": {PNG_MEDIA_TYPE: {}}, "description": "the preview"}},
    )
    def sample_preview(job_id: str, index: int) -> Response:
        """The sample drawn as `tcgen preview` draws it: both depth images side by side with
        boxes, the target pair, attach points and rotations."""
        path, entry = find_sample(listed, job_id, index)
        key = (entry.sha256, index)
        png = cache.get(key)
        if png is None:
            png = encode_png(read(path, index))
            cache.put(key, png)
        return Response(png, media_type=PNG_MEDIA_TYPE)

    return api
