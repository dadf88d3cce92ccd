"""From a depth map to metric geometry on the table: the table plane, each part's pixels.

Everything after this module works in the *table frame*: the plane fitted to the depth itself
(so a camera pose that is a little off tilts nothing), z up along its normal, x along the world
x axis laid onto the plane, origin under the world origin. With a good camera pose it is the
world frame; `View.world_from_table` maps it there for the plan's output.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from tcgen import Camera

RANSAC_SAMPLES = 1500  # pixels drawn for the plane fit
RANSAC_TRIES = 48
RANSAC_TOLERANCE = 0.012  # m: covers disparity quantisation steps at 320 px wide and 1.2 m
MAX_PRIOR_ANGLE = np.deg2rad(30.0)  # the fitted table may differ this much from the pose's
MIN_TABLE_FRACTION = 0.2  # of valid pixels: less and the plane is not the table's
MIN_HEIGHT = 0.004  # m: nothing thinner stands out of a depth sensor's noise
NOISE_QUANTILE = 99.5  # of the table's filtered depths below its plane: the height threshold
MIN_PART_PIXELS = 6  # fewer pixels above the table are speckle, whatever their height
CLEAR = 2.0  # a reading this many thresholds up is an object even where its neighbours are not
NOISE_BLOB_PIXELS = 60  # the table's noise blobs stay below this size (measured: 41 at 640x480)
NOISE_BLOB_HEIGHT = 1.5  # and their median height below this many thresholds (measured: 1.47)
MIN_BOX_MATCH = 0.5  # box IoU with which barely raised pieces must fill their box to count
MIN_BOX_COVER = 0.2  # and below the threshold, the share of the box they must cover (bare
# table passes this in 1.5% of boxes, a blade one sensor step thick in half of them)
MIN_PIECE = 0.1  # of the part's main piece: smaller pieces are sensor speckle, not part


class PerceptionError(ValueError):
    """The depth shows no table, or no part where one was predicted."""


@dataclass
class View:
    """One depth map back-projected into the table frame."""

    camera: Camera
    depth: np.ndarray  # (H, W) float32 metres, 0 = no reading
    valid: np.ndarray  # (H, W) bool
    table_points: np.ndarray  # (H, W, 3) float32, table frame; z is the height above the table
    world_from_table: np.ndarray  # 4x4
    table_from_camera: np.ndarray  # 4x4
    threshold: float  # m: heights above this are objects
    smoothed_height: np.ndarray  # (H, W) float32, 3x3 median: speckle-free for thresholds
    plane_rms: float  # m, of the table's own residuals

    @property
    def height(self) -> np.ndarray:
        return self.table_points[..., 2]

    def _above(self, threshold: float, crop: tuple[slice, slice] = (slice(None), slice(None))):
        """Pixels above the table (in `crop`): their own reading says so, and so does the
        speckle-free height around them (a pixel at an object's edge that reads the table
        behind it is table, though its neighbours are not), unless the reading alone is far
        above noise (a part one or two pixels thin, which the median filter wipes out)."""
        height = self.height[crop]
        smoothed = self.smoothed_height[crop]
        clear = (smoothed > threshold) | (height > CLEAR * threshold)
        return self.valid[crop] & (height > threshold) & clear

    def objects(self) -> np.ndarray:
        """Pixels of anything standing on the table."""
        return self._above(self.threshold)

    def part_pixels(self, box: np.ndarray) -> np.ndarray:
        """The pixels of the part in `box`: above the table, the pieces that fill the box.

        A box is drawn around one part, so that part reaches its sides while a neighbour
        reaching in does not: the piece whose extent best matches the box is the part, and
        other pieces join it only where they widen that match (the same part cut in two by an
        occluder). The table's own noise makes small, barely raised blobs above the threshold
        (a disparity step over a patch of table), so first only pieces that stand clear of
        those count; a part no clearer than them (a blade lying flat) is taken only if its
        pieces fill the box, at the threshold, then at half of it where they must also cover
        a good share of the box: bare table passes that in one box in seventy.
        """
        h, w = self.depth.shape
        x1, y1 = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
        x2, y2 = min(int(np.ceil(box[2])), w), min(int(np.ceil(box[3])), h)
        if x2 - x1 < 1 or y2 - y1 < 1:
            raise PerceptionError(f"box {np.round(box, 1).tolist()} lies outside the image")
        crop = (slice(y1, y2), slice(x1, x2))
        local_box = np.array([box[0] - x1, box[1] - y1, box[2] - x1, box[3] - y1])
        height = self.height[crop]
        found = None
        for level, threshold in enumerate((self.threshold, self.threshold, 0.5 * self.threshold)):
            above = self._above(threshold, crop)
            n, labels, stats, _ = cv2.connectedComponentsWithStats(above.astype(np.uint8), 8)
            areas = stats[:, cv2.CC_STAT_AREA]
            pieces = [c for c in range(1, n) if areas[c] >= MIN_PART_PIXELS]
            if level == 0:  # pieces that stand clear of the table's noise
                pieces = [
                    c
                    for c in pieces
                    if areas[c] >= NOISE_BLOB_PIXELS
                    or np.median(height[labels == c]) >= NOISE_BLOB_HEIGHT * threshold
                ]
            keep, score = _fill_box(pieces, stats, local_box)
            cover = areas[keep].sum() / above.size if keep else 0.0
            if keep and (
                level == 0 or (score >= MIN_BOX_MATCH and (level == 1 or cover >= MIN_BOX_COVER))
            ):
                found = keep, labels
                break
        if found is None:
            raise PerceptionError(
                f"no part above the table in box {np.round(box, 1).tolist()} "
                f"(nothing clearly higher than {1000 * self.threshold:.1f} mm)"
            )
        keep, labels = found
        mask = np.zeros((h, w), dtype=bool)
        mask[crop] = np.isin(labels, keep)
        return mask

    def pixel_size(self, mask: np.ndarray) -> float:
        """Metres one pixel spans on the part (median depth over the focal length)."""
        K = self.camera.intrinsics
        return float(np.median(self.depth[mask]) / K[0, 0])


def _extent(stat: np.ndarray) -> np.ndarray:
    """(x1, y1, x2, y2) of a connected component from its OpenCV stats row."""
    x, y = stat[cv2.CC_STAT_LEFT], stat[cv2.CC_STAT_TOP]
    return np.array([x, y, x + stat[cv2.CC_STAT_WIDTH], y + stat[cv2.CC_STAT_HEIGHT]], float)


def _union(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])])


def _box_iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def _fill_box(pieces: list[int], stats: np.ndarray, box: np.ndarray) -> tuple[list[int], float]:
    """The pieces that make up the part in `box`, and how well their extent matches it."""
    if not pieces:
        return [], 0.0
    areas = stats[:, cv2.CC_STAT_AREA]
    extents = {c: _extent(stats[c]) for c in pieces}
    best = max(pieces, key=lambda c: (round(_box_iou(extents[c], box), 6), areas[c], -c))
    keep, extent = [best], extents[best]
    score = _box_iou(extent, box)
    for c in sorted(pieces, key=lambda c: (-areas[c], c)):
        if c == best or areas[c] < MIN_PIECE * areas[best]:
            continue
        merged = _union(extent, extents[c])
        if _box_iou(merged, box) > score + 1e-9:
            keep.append(c)
            extent, score = merged, _box_iou(merged, box)
    return keep, score


def _refine(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points: the smallest singular vector of their spread."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    n = vt[2]
    return n, float(n @ centre)


def fit_table(depth: np.ndarray, valid: np.ndarray, camera: Camera) -> tuple[np.ndarray, float]:
    """The table plane (unit normal towards the camera, offset) in the camera frame.

    RANSAC over a fixed random subset of pixels (seeded: the same depth, the same plane),
    keeping hypotheses within MAX_PRIOR_ANGLE of the plane the camera pose implies, then two
    least-squares refinements on the inliers. The floor past the table's edge is parallel to
    it but covers less of the image, so the most inliers win.
    """
    if valid.sum() < 100:
        raise PerceptionError("the depth map has almost no readings")
    rng = np.random.default_rng(0)
    drawn = rng.integers(0, valid.size, size=4 * RANSAC_SAMPLES)
    drawn = drawn[valid.ravel()[drawn]][:RANSAC_SAMPLES]
    subset = camera.rays().reshape(-1, 3)[drawn] * depth.ravel()[drawn, None].astype(np.float64)
    prior = camera.world_from_camera[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    a, b, c = (subset[rng.integers(0, len(subset), size=RANSAC_TRIES)] for _ in range(3))
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    normals = normals / np.maximum(length, 1e-12)[:, None]
    offsets = np.einsum("ij,ij->i", normals, a)
    counts = (np.abs(subset @ normals.T - offsets) < RANSAC_TOLERANCE).sum(axis=0)
    usable = (length > 1e-9) & (np.abs(normals @ prior) >= np.cos(MAX_PRIOR_ANGLE))
    counts = np.where(usable, counts, 0)
    k = int(np.argmax(counts))
    if counts[k] < MIN_TABLE_FRACTION * len(subset):
        raise PerceptionError("no table plane in the depth map (is the camera pose right?)")
    best = normals[k], float(offsets[k])
    n, d = best
    for tolerance in (RANSAC_TOLERANCE, 0.5 * RANSAC_TOLERANCE):
        inliers = subset[np.abs(subset @ n - d) < tolerance]
        n, d = _refine(inliers)
    if d > 0:  # the camera (origin) is on the side the normal points to
        n, d = -n, -d
    return n, d


def _table_frame(n_cam: np.ndarray, d_cam: float, world_cam: np.ndarray) -> np.ndarray:
    """World-from-table: z the fitted normal, x the world's x laid onto the plane."""
    R, t = world_cam[:3, :3], world_cam[:3, 3]
    n = R @ n_cam
    d = d_cam + n @ t  # plane n . x = d in the world
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 0.5:  # a plane standing on edge: no sensible x
        raise PerceptionError("the fitted table plane is not horizontal in the world")
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(n, x), n], axis=1)
    T[:3, 3] = d * n
    return T


def perceive(depth: np.ndarray, camera: Camera, table: View | None = None) -> View:
    """Back-project a depth map (metres) and fit the table under it.

    `table`, a view of the same camera, lends its fitted table and height threshold: the
    tool scene and the parts scene lie on one table, so the tool's needs no fit of its own.
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.shape != (camera.height, camera.width):
        raise PerceptionError(
            f"depth is {depth.shape[1]}x{depth.shape[0]} but the camera is "
            f"{camera.width}x{camera.height}"
        )
    valid = depth > 0
    if table is None:
        n, d = fit_table(depth, valid, camera)
        world_table = _table_frame(n, d, camera.world_from_camera)
        table_cam = np.linalg.inv(world_table) @ camera.world_from_camera
    else:
        world_table, table_cam = table.world_from_table, table.table_from_camera
    # cv2.transform: one pass in C++, where numpy's matmul on (N, 3) waits for BLAS threads
    table_points = cv2.transform(camera.points(depth), table_cam[:3].astype(np.float32))
    height = np.where(valid, table_points[..., 2], 0).astype(np.float32)
    smoothed = cv2.medianBlur(height, 3)
    if table is None:
        on_table = valid & (np.abs(height) < RANSAC_TOLERANCE)
        plane_rms = float(np.sqrt(np.mean(height[on_table] ** 2)))
        # below the table there is only noise, and it is as deep as it is high above: thin
        # parts lying on the table would count as noise above it
        below = -smoothed[on_table & (smoothed < 0) & (smoothed > -RANSAC_TOLERANCE)]
        threshold = max(
            MIN_HEIGHT, float(np.percentile(below, NOISE_QUANTILE)) if below.size else 0
        )
    else:
        plane_rms, threshold = table.plane_rms, table.threshold
    return View(
        camera=camera,
        depth=depth,
        valid=valid,
        table_points=table_points,
        world_from_table=world_table,
        table_from_camera=table_cam,
        threshold=threshold,
        smoothed_height=smoothed,
        plane_rms=plane_rms,
    )
