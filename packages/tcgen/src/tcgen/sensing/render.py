"""Depth and instance-mask rendering: OpenGL through EGL (default) or pybullet's TinyRenderer.

pybullet's renderer takes about 70 ms for one 640x480 image on these machines; a depth-only
OpenGL pass on Mesa's llvmpipe takes about 10 ms, so EGL is the default and pybullet's renderer
is kept as the reference it is tested against (they agree to well under 1 mm).
The shader writes the camera-frame z of each fragment, interpolated perspective-correctly, so
the depth is exact z-depth, not a re-linearised depth buffer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

NEAR, FAR = 0.05, 20.0
TABLE_HALF_SIZE = 0.5
FLOOR_Z = -0.75  # what the camera sees past the table's edge


@dataclass
class Mesh:
    """A triangle mesh in the camera frame with its instance id (0 = background)."""

    vertices: np.ndarray  # (N, 3) camera frame, metres
    faces: np.ndarray  # (M, 3)
    mask_id: int


@dataclass
class Rendering:
    depth: np.ndarray  # (H, W) float32 z-depth in metres, 0 where nothing is hit
    mask: np.ndarray  # (H, W) uint8 instance ids
    solo_pixels: dict[int, int]  # pixels each object covers when nothing hides it


def background_meshes(world_to_camera: np.ndarray) -> list[Mesh]:
    """The table top and the floor around it, in the camera frame, as id 0."""
    h, f = TABLE_HALF_SIZE, 6.0
    quads = [
        np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], dtype=np.float64),
        np.array([[-f, -f, FLOOR_Z], [f, -f, FLOOR_Z], [f, f, FLOOR_Z], [-f, f, FLOOR_Z]]),
    ]
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    R, t = world_to_camera[:3, :3], world_to_camera[:3, 3]
    return [Mesh(q @ R.T + t, faces, 0) for q in quads]


def gl_projection(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Clip-from-camera matrix for OpenCV camera axes and pixel-centre conventions.

    Row v of the image lands in framebuffer row v (GL's y is flipped here), so the pixels come
    back from `read` in image order with no flip.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return np.array(
        [
            [2 * fx / width, 0, 2 * (cx + 0.5) / width - 1, 0],
            [0, 2 * fy / height, 2 * (cy + 0.5) / height - 1, 0],
            [0, 0, (FAR + NEAR) / (FAR - NEAR), -2 * FAR * NEAR / (FAR - NEAR)],
            [0, 0, 1, 0],
        ],
        dtype=np.float32,
    )


_VERTEX_SHADER = """
#version 330
uniform mat4 projection;
in vec3 position;
in float object_id;
out float depth;
flat out int id;
void main() {
    depth = position.z;
    id = int(object_id + 0.5);
    gl_Position = projection * vec4(position, 1.0);
}
"""
_FRAGMENT_SHADER = """
#version 330
in float depth;
flat in int id;
layout(location = 0) out float out_depth;
layout(location = 1) out uint out_id;
void main() {
    out_depth = depth;
    out_id = uint(id);
}
"""


class GLRenderer:
    """Offscreen OpenGL 3.3 on EGL (llvmpipe on CPU machines); one per process."""

    def __init__(self) -> None:
        import moderngl

        # llvmpipe starts one thread per core by default; with a worker per core that
        # oversubscribes, so each worker renders on one thread unless told otherwise.
        os.environ.setdefault("LP_NUM_THREADS", "1")
        self._gl = moderngl
        self.ctx = moderngl.create_standalone_context(backend="egl")
        self.program = self.ctx.program(
            vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER
        )
        self._targets: dict[tuple[int, int], object] = {}

    def _framebuffer(self, width: int, height: int):
        if (width, height) not in self._targets:
            ctx = self.ctx
            self._targets[(width, height)] = ctx.framebuffer(
                [
                    ctx.renderbuffer((width, height), 1, dtype="f4"),
                    ctx.renderbuffer((width, height), 1, dtype="u1"),
                ],
                ctx.depth_renderbuffer((width, height)),
            )
        return self._targets[(width, height)]

    def render(self, meshes: list[Mesh], K: np.ndarray, width: int, height: int) -> Rendering:
        gl, ctx = self._gl, self.ctx
        vertices, indices, ranges = _pack(meshes)
        vbo = ctx.buffer(vertices.tobytes())
        ibo = ctx.buffer(indices.tobytes())
        vao = ctx.vertex_array(
            self.program,
            [(vbo, "3f 1f", "position", "object_id")],
            index_buffer=ibo,
            index_element_size=4,
        )
        self.program["projection"].write(gl_projection(K, width, height).T.tobytes())
        fbo = self._framebuffer(width, height)
        fbo.use()
        # glClear honours the write masks, which the counting passes below leave off
        fbo.color_mask = ((True,) * 4, (True,) * 4)
        fbo.depth_mask = True
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(gl.DEPTH_TEST)
        vao.render(gl.TRIANGLES)
        depth = np.frombuffer(fbo.read(attachment=0, components=1, dtype="f4"), np.float32)
        ids = np.frombuffer(fbo.read(attachment=1, components=1, dtype="u1"), np.uint8)

        # pixels each object would cover alone: draw it alone into a cleared depth buffer,
        # then count the fragments that equal the nearest depth (one per covered pixel, where a
        # plain count would also count the back faces)
        fbo.color_mask = ((False,) * 4, (False,) * 4)
        solo = {}
        for mask_id, (first, count) in ranges.items():
            ctx.depth_func = "<"
            fbo.depth_mask = True
            fbo.clear(depth=1.0)
            vao.render(gl.TRIANGLES, vertices=count, first=first)
            ctx.depth_func = "=="
            fbo.depth_mask = False
            query = ctx.query(samples=True)
            with query:
                vao.render(gl.TRIANGLES, vertices=count, first=first)
            solo[mask_id] = int(query.samples)
        ctx.depth_func = "<"
        for obj in (vao, vbo, ibo):
            obj.release()
        return Rendering(
            depth.reshape(height, width).copy(),
            ids.reshape(height, width).copy(),
            solo,
        )


def _pack(meshes: list[Mesh]):
    """One vertex buffer (x, y, z, id) and one index buffer; index ranges per object id."""
    vertex_blocks, index_blocks, ranges = [], [], {}
    base = first = 0
    for m in meshes:
        ids = np.full((len(m.vertices), 1), m.mask_id, dtype=np.float32)
        vertex_blocks.append(np.hstack([m.vertices.astype(np.float32), ids]))
        index_blocks.append((m.faces + base).astype(np.uint32).ravel())
        if m.mask_id:
            ranges[m.mask_id] = (first, m.faces.size)
        base += len(m.vertices)
        first += m.faces.size
    return np.vstack(vertex_blocks), np.concatenate(index_blocks), ranges


class PybulletRenderer:
    """pybullet's TinyRenderer: slower, needs no OpenGL; the reference for the EGL renderer."""

    def __init__(self) -> None:
        from ..bullet import pybullet as pb

        self.pb = pb
        self.client = pb.connect(pb.DIRECT)

    def render(self, meshes: list[Mesh], K: np.ndarray, width: int, height: int) -> Rendering:
        pb, c = self.pb, self.client
        pb.resetSimulation(physicsClientId=c)
        uids = {}
        for m in meshes:
            shape = pb.createVisualShape(
                pb.GEOM_MESH,
                vertices=m.vertices.tolist(),
                indices=m.faces.ravel().tolist(),
                physicsClientId=c,
            )
            uid = pb.createMultiBody(0, -1, shape, physicsClientId=c)
            uids[uid] = m.mask_id
        depth, seg = self._capture(K, width, height)
        mask = np.zeros(seg.shape, np.uint8)
        for uid, mask_id in uids.items():
            mask[seg == uid] = mask_id
        solo = {}
        for uid, mask_id in uids.items():
            if not mask_id:
                continue
            for other in uids:  # hide everything else by moving it behind the camera
                if other != uid:
                    pb.resetBasePositionAndOrientation(other, [0, 0, -100], [0, 0, 0, 1], c)
            solo[mask_id] = int((self._capture(K, width, height)[1] == uid).sum())
            for other in uids:
                pb.resetBasePositionAndOrientation(other, [0, 0, 0], [0, 0, 0, 1], c)
        return Rendering(depth, mask, solo)

    def _capture(self, K, width, height):
        pb = self.pb
        # pybullet wants an OpenGL camera (y up, looking down -z): flip OpenCV's y and z
        view = np.diag([1.0, -1.0, -1.0, 1.0])
        # TinyRenderer samples half a pixel left of and below OpenGL's pixel centres; moving the
        # principal point by that much makes both renderers sample the same points
        K = K + np.array([[0, 0, -0.5], [0, 0, 0.5], [0, 0, 0]])
        P = gl_projection(K, width, height).astype(np.float64)
        P = P @ view  # the view flips OpenCV to GL axes; the projection takes OpenCV axes
        P[1, :] *= -1  # pybullet's image rows run top-down: flip back to GL's y up
        _, _, _, zbuf, seg = pb.getCameraImage(
            width,
            height,
            viewMatrix=view.T.ravel().tolist(),
            projectionMatrix=P.T.ravel().tolist(),
            renderer=pb.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )
        zbuf = np.asarray(zbuf, np.float64).reshape(height, width)
        seg = np.asarray(seg, np.int64).reshape(height, width)
        z = 2.0 * zbuf - 1.0
        depth = (2.0 * NEAR * FAR / (FAR + NEAR - z * (FAR - NEAR))).astype(np.float32)
        depth[seg < 0] = 0.0
        return depth, seg


_RENDERERS: dict[str, object] = {}


def make_renderer(name: str):
    """The process's renderer of that name ('egl' or 'pybullet'), made on first use."""
    if name not in _RENDERERS:
        if name == "egl":
            try:
                _RENDERERS[name] = GLRenderer()
            except Exception as e:  # no libEGL, or no OpenGL 3.3 on it
                raise RuntimeError(
                    f"cannot open an OpenGL context through EGL ({e}); "
                    "install Mesa's libEGL (Debian: libegl1) or use --renderer pybullet"
                ) from e
        elif name == "pybullet":
            _RENDERERS[name] = PybulletRenderer()
        else:
            raise ValueError(f"unknown renderer {name!r}")
    return _RENDERERS[name]
