"""Part-labelled silhouettes of posed bodies: the SPE render kernel (``kernels/render.cl``) driven as task
graphs, and a numpy reference that must agree with it pixel for pixel.

The camera is a pinhole looking down -z of camera space: a posed body (metres, y up, facing +z) is placed
``distance`` metres in front of it. Each task renders one band of rows of one pose into the local store
(labels + z-buffer) and puts the labels to main memory.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellsim.errors import CellsimError
from cellsim.graph import TaskGraph
from cellsim.machine import Machine

SUPERSAMPLE = 4   # templates are rendered at this multiple of their side, then area-averaged


@dataclass(frozen=True)
class Camera:
    width: int = 64
    height: int = 64
    focal: float = 64.0        # pixels
    distance: float = 4.5      # metres from the camera to the body's root
    look_y: float = 0.0        # camera-space y of the image centre row, metres at the root

    def to_camera(self, world: np.ndarray, root: np.ndarray) -> np.ndarray:
        """World points (body facing +z, toward the camera) to camera space (z = depth, > 0)."""
        c = world - root
        return np.stack([c[..., 0], c[..., 1] - self.look_y, self.distance - c[..., 2]], axis=-1)


def camera_for(S: int) -> Camera:
    """The template camera: a 2.2 m tall window (a body with raised arms) spans the S-pixel crop at 4.5 m."""
    return Camera(S, S, focal=S * 4.5 / 2.2)


def fine_camera(S: int, k: int = SUPERSAMPLE) -> Camera:
    """The template camera at ``k`` times its resolution (what templates are rendered with)."""
    c = camera_for(S)
    return Camera(k * S, k * S, focal=k * c.focal, distance=c.distance)


def pack_mesh(cam_vertices: np.ndarray, faces: np.ndarray, parts: np.ndarray) -> np.ndarray:
    """The render kernel's input bytes: float4 vertices then int2 packed faces."""
    V = np.zeros((len(cam_vertices), 4), np.float32)
    V[:, :3] = cam_vertices
    F = np.empty((len(faces), 2), np.int32)
    F[:, 0] = faces[:, 0] | (faces[:, 1] << 16)
    F[:, 1] = faces[:, 2] | (parts.astype(np.int32) << 16)
    raw = np.concatenate([V.view(np.uint8).ravel(), F.view(np.uint8).ravel()])
    return np.concatenate([raw, np.zeros(-len(raw) % 16, np.uint8)])  # DMA sizes are multiples of 16


def render_reference(cam_vertices, faces, parts, cam: Camera) -> np.ndarray:
    """The same rasterisation in numpy (float32 arithmetic in the same order)."""
    f32 = np.float32
    W, H = cam.width, cam.height
    lab = np.zeros((H, W), np.uint8)
    zb = np.full((H, W), np.inf, f32)
    V = cam_vertices.astype(f32)
    f, cx, cy = f32(cam.focal), f32(W / 2), f32(H / 2)
    for (i0, i1, i2), part in zip(faces, parts):
        a, b, c = V[i0], V[i1], V[i2]
        if a[2] <= 0 or b[2] <= 0 or c[2] <= 0:
            continue
        ax, ay = cx + f * a[0] / a[2], cy - f * a[1] / a[2]
        bx, by = cx + f * b[0] / b[2], cy - f * b[1] / b[2]
        qx, qy = cx + f * c[0] / c[2], cy - f * c[1] / c[2]
        area = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
        if abs(area) < f32(1e-12):
            continue
        inv = f32(1) / area
        x0, x1 = max(0, int(np.floor(min(ax, bx, qx)))), min(W - 1, int(np.ceil(max(ax, bx, qx))))
        y0, y1 = max(0, int(np.floor(min(ay, by, qy)))), min(H - 1, int(np.ceil(max(ay, by, qy))))
        if x1 < x0 or y1 < y0:
            continue
        px = np.arange(x0, x1 + 1, dtype=f32) + f32(0.5)
        py = (np.arange(y0, y1 + 1, dtype=f32) + f32(0.5))[:, None]
        w0 = ((bx - px) * (qy - py) - (by - py) * (qx - px)) * inv
        w1 = ((qx - px) * (ay - py) - (qy - py) * (ax - px)) * inv
        w2 = f32(1) - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        z = w0 * a[2] + w1 * b[2] + w2 * c[2]
        sub = zb[y0:y1 + 1, x0:x1 + 1]
        win = inside & (z < sub)
        sub[win] = z[win]
        lab[y0:y1 + 1, x0:x1 + 1][win] = part
    return lab


def band_rows(cam: Camera, machine: Machine, n_vertices: int, n_faces: int) -> int:
    """Rows per band: as many as fit the local store beside the mesh, at most the image."""
    mesh = 16 * n_vertices + 8 * n_faces
    free = machine.ls_data_bytes - mesh - 4 * 128
    per_row = 5 * cam.width
    rows = max(1, min(cam.height, free // per_row))
    return int(rows)


def render_graph(machine: Machine, meshes: list[np.ndarray], n_vertices: int, n_faces: int,
                 cam: Camera, name: str = "render") -> tuple[TaskGraph, object]:
    """Render each packed mesh (``pack_mesh``) into one W x H label image; returns the graph and the output
    region (images back to back)."""
    g = TaskGraph(machine, name)
    W, H = cam.width, cam.height
    if W % 16:
        raise ValueError(f"render: image width {W} must be a multiple of 16 (each band is one DMA of whole rows)")
    bh = band_rows(cam, machine, n_vertices, n_faces)
    mesh_bytes = len(meshes[0])
    src = g.region("meshes", np.concatenate(meshes))
    out = g.region("labels", nbytes=len(meshes) * W * H)
    lab_bytes = -(-W * bh // 16) * 16
    for k in range(len(meshes)):
        for y0 in range(0, H, bh):
            rows = min(bh, H - y0)
            tname = f"{name}{k}_y{y0}"
            p = g.plan(tname)
            mbuf = p.ls.alloc("mesh", -(-mesh_bytes // 16) * 16)
            obuf = p.ls.alloc("band", lab_bytes + 4 * W * bh)
            p.get_span(mbuf, src, mesh_bytes, 0, src_off=k * mesh_bytes)
            p.wait(0)
            p.compute(0, mbuf, obuf, mesh_bytes, dst_size=obuf.size, units=n_faces, name="render band")
            p.put_span(obuf, out, W * rows, 1, dst_off=(k * H + y0) * W)
            p.wait(1)
            params = np.array([cam.focal, W / 2, H / 2, y0, rows, W, n_vertices, n_faces], np.float32)
            g.spe_task(tname, "render", p, reads=[src.slice(k * mesh_bytes, mesh_bytes)],
                       writes=[out.slice((k * H + y0) * W, W * rows)], params=params)
    return g, out


# ---------------------------------------------------------------------------- cost harness input
# Oclgrind gives a work-group 32 KB of local memory, so the counted input is a band of 16 rows of a 64 x 64
# image through the torso and the triangles whose bounding box meets it (the body's triangles are ~0.1 pixel
# each at this size: setup and culling dominate, as in a full band).
COST_CAMERA = Camera(64, 64, focal=64 * 4.5 / 2.2)
COST_BAND = (24, 16)


def _cost_mesh():
    from .assets import bvh_path
    from .body import load_body
    from .bvh import read_bvh
    from .skin import Rig
    body = load_body("M170-92")
    motion = read_bvh(bvh_path("63_07"))
    rig = Rig(body, motion)
    R, _ = motion.world([200])
    Q, p = rig.bone_transforms(R)
    V = COST_CAMERA.to_camera(rig.pose_vertices(Q, p)[0], p[0, 0])
    y = COST_CAMERA.height / 2 - COST_CAMERA.focal * V[:, 1] / V[:, 2]
    fy = y[body.faces]
    y0, bh = COST_BAND
    meets = (fy.max(axis=1) >= y0 - 1) & (fy.min(axis=1) <= y0 + bh + 1)
    faces, parts = body.faces[meets], body.face_part[meets]
    order = np.random.default_rng(0).permutation(len(faces))
    return V, faces[order], parts[order]


def _subset(n):
    """The cost mesh's first ``n`` triangles; more than meet the band is refused (``F[:n]`` would silently
    give fewer, and the harness would count them as ``n``)."""
    V, F, parts = _cost_mesh()
    if n > len(F):
        raise CellsimError(f"render's cost input: {n} triangles asked, only {len(F)} of the body's meet the band")
    F = F[:n]
    used, inv = np.unique(F, return_inverse=True)
    return V[used], inv.reshape(F.shape).astype(np.int32), parts[:n]


def cost_layout(n: int):
    """(ls_bytes, src_off, dst_off, nbytes, arg) of the render harness for ``n`` triangles."""
    V, F, _ = _subset(n)
    mesh = 16 * len(V) + 8 * n
    mesh += -mesh % 16
    w, bh = COST_CAMERA.width, COST_BAND[1]
    return mesh + w * bh + 4 * w * bh, 0, mesh, mesh, 0


def cost_input(n: int):
    """Local-store bytes (mesh, empty band) and camera parameters for ``n`` triangles meeting the band."""
    V, F, parts = _subset(n)
    cam = COST_CAMERA
    y0, bh = COST_BAND
    params = np.array([cam.focal, cam.width / 2, cam.height / 2, y0, bh, cam.width, len(V), n], np.float32)
    return pack_mesh(V, F, parts), params.tobytes()
