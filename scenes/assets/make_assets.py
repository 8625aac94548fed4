"""Build the meshes the shipped scenes use.

    python scenes/assets/make_assets.py             # writes every asset below
    python scenes/assets/make_assets.py mountain    # only mountain.obj (numpy only, no Blender)
    python scenes/assets/make_assets.py horse       # only sand_horse.obj (needs the bpy wheel)

``sand_horse.obj`` stands in for the paper's horse (Fig. 9), which cannot be fetched here: a
body, neck, head and four legs from Blender's primitives (the ``bpy`` wheel, headless), fused
by exact boolean unions into one closed mesh (the solver fills its inside, so it must be
watertight). Z is up, the horse faces +X, its hooves stand on z = 0 and it is about 0.5 m long.

``mountain.obj`` stands in for the paper's mountain model (Fig. 10, 15): a heightfield built
with numpy alone, deterministically (no random numbers). Its footprint is x in [0, 2], y in
[0, 1] m; the ground is at z = 0 and the main peak, at (0.45, 0.5), rises to about 0.56 m.
Two lower peaks stand beside it, six radial spurs and gullies run down from the summit (a
gully points straight down the +X flank, where the mudslide starts), a low ridge crosses the
foot of the slope and the terrain flattens to a plain at x > 1.4. It is a closed watertight
solid, so the engine's mesh-to-level-set sees a solid: the heightfield on top, four vertical
skirt walls and a flat bottom at z = -0.1 (below the domain floor of the scenes, which
therefore meets solid ground everywhere). Every face is wound counter-clockwise seen from
outside.
"""

import math
import sys
from pathlib import Path

import numpy as np

try:
    import bpy
except ImportError:  # the mountain needs only numpy
    bpy = None

HERE = Path(__file__).resolve().parent


def primitive(kind: str, location, scale, rotation=(0.0, 0.0, 0.0), **kwargs):
    getattr(bpy.ops.mesh, f"primitive_{kind}_add")(location=location, rotation=rotation, **kwargs)
    obj = bpy.context.active_object
    obj.scale = scale
    return obj


def horse():
    body = primitive("uv_sphere", (0.0, 0.0, 0.30), (0.24, 0.10, 0.10), segments=32, ring_count=16)
    parts = [
        primitive("cylinder", (0.19, 0.0, 0.42), (0.05, 0.05, 0.12), rotation=(0.0, 0.6, 0.0),
                  vertices=24),  # neck
        primitive("uv_sphere", (0.27, 0.0, 0.52), (0.09, 0.045, 0.045), rotation=(0.0, 0.5, 0.0),
                  segments=24, ring_count=12),  # head
    ]
    for x in (-0.15, 0.15):
        for y in (-0.05, 0.05):
            parts.append(primitive("cylinder", (x, y, 0.13), (0.03, 0.03, 0.13), vertices=16))  # legs
    parts.append(primitive("cylinder", (-0.27, 0.0, 0.27), (0.02, 0.02, 0.08), rotation=(0.0, -0.5, 0.0),
                           vertices=12))  # tail
    bpy.context.view_layer.objects.active = body
    for part in parts:
        union = body.modifiers.new("union", "BOOLEAN")
        union.operation = "UNION"
        union.solver = "EXACT"
        union.object = part
        bpy.ops.object.modifier_apply(modifier=union.name)
        bpy.data.objects.remove(part)
    return body


def write_horse():
    if bpy is None:
        raise SystemExit("sand_horse.obj needs Blender's bpy module (pip install bpy)")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = horse()
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    out = HERE / "sand_horse.obj"
    bpy.ops.wm.obj_export(filepath=str(out), export_selected_objects=True, export_materials=False,
                          export_uv=False, export_normals=False, forward_axis="Y", up_axis="Z",
                          apply_modifiers=True)
    print(f"wrote {out}")


# -- the mountain -------------------------------------------------------------------------------
MOUNTAIN_SIZE = (2.0, 1.0)  # m, the footprint along X and Y
MOUNTAIN_SAMPLES = (81, 41)  # heightfield vertices along X and Y (2.5 cm apart)
MOUNTAIN_BOTTOM = -0.1  # m, the flat underside
MOUNTAIN_MIN_TOP = 0.004  # m: the plain, just above the ground (and above the bottom)
SUMMIT = (0.45, 0.5)  # m, the main peak


def gaussian(x, y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def mountain_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Terrain height (m) over the footprint: three Gaussian peaks, radial spurs around the
    summit, a valley down the +X flank between two side ridges, ripples on the slope and a
    low ridge across its foot."""
    h = (0.56 * gaussian(x, y, *SUMMIT, 0.42, 0.32)  # the main peak
         + 0.22 * gaussian(x, y, 0.22, 0.12, 0.16, 0.14)  # a shoulder in the (-X, -Y) corner
         + 0.18 * gaussian(x, y, 0.30, 0.92, 0.16, 0.12))  # and one in the (-X, +Y) corner
    dx, dy = x - SUMMIT[0], y - SUMMIT[1]
    r = np.hypot(dx, dy)
    theta = np.arctan2(dy, dx)
    envelope = (r / 0.25) ** 2 * np.exp(1.0 - (r / 0.25) ** 2)  # 0 at the summit, 1 at r = 0.25 m
    h -= 0.03 * np.cos(6.0 * theta) * envelope * np.exp(-(r / 0.7) ** 2)  # spurs; a gully at theta = 0
    # The valley: from just below the summit down to the plain, 11 cm wide (sigma), up to 9 cm
    # deep, between two side ridges that fade out at the foot of the slope.
    head = np.clip((x - SUMMIT[0]) / 0.2, 0.0, 1.0)
    foot = np.exp(-np.maximum(x - 1.2, 0.0) ** 2 / (2 * 0.15**2))
    h -= 0.09 * head * foot * np.exp(-0.5 * ((y - 0.5) / 0.11) ** 2)
    h += 0.07 * head * foot * np.exp(-0.5 * ((np.abs(y - 0.5) - 0.27) / 0.07) ** 2)
    h += 0.025 * gaussian(x, y, 1.3, 0.5, 0.05, 10.0) * (0.6 + 0.4 * np.cos(2 * math.pi * y))  # the foot ridge
    h += 0.006 * np.sin(2 * math.pi * (3.0 * x + 1.0 * y)) * np.exp(-((x - 1.0) / 0.5) ** 2)  # ripples
    return np.maximum(h, MOUNTAIN_MIN_TOP)


def mountain_mesh() -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), triangles (T, 3)) of the closed mountain solid."""
    nx, ny = MOUNTAIN_SAMPLES
    xs = np.linspace(0.0, MOUNTAIN_SIZE[0], nx)
    ys = np.linspace(0.0, MOUNTAIN_SIZE[1], ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    top = np.stack([gx, gy, mountain_height(gx, gy)], axis=-1).reshape(-1, 3)
    bottom = top.copy()
    bottom[:, 2] = MOUNTAIN_BOTTOM
    vertices = np.concatenate([top, bottom])
    t = lambda i, j: i * ny + j  # noqa: E731  a top vertex
    b = lambda i, j: nx * ny + i * ny + j  # noqa: E731  the bottom vertex under it
    tris = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            # top faces up (+Z), bottom faces down; alternate the diagonal for symmetry
            a, c, d, e = t(i, j), t(i + 1, j), t(i + 1, j + 1), t(i, j + 1)
            if (i + j) % 2 == 0:
                tris += [(a, c, d), (a, d, e)]
            else:
                tris += [(a, c, e), (c, d, e)]
            a, c, d, e = b(i, j), b(i + 1, j), b(i + 1, j + 1), b(i, j + 1)
            if (i + j) % 2 == 0:
                tris += [(a, d, c), (a, e, d)]
            else:
                tris += [(a, e, c), (c, e, d)]
    # The skirt: walk the border counter-clockwise seen from above; each edge's wall faces out.
    border = ([(i, 0) for i in range(nx - 1)] + [(nx - 1, j) for j in range(ny - 1)]
              + [(i, ny - 1) for i in range(nx - 1, 0, -1)] + [(0, j) for j in range(ny - 1, 0, -1)])
    for k, (i0, j0) in enumerate(border):
        i1, j1 = border[(k + 1) % len(border)]
        tris += [(b(i0, j0), b(i1, j1), t(i1, j1)), (b(i0, j0), t(i1, j1), t(i0, j0))]
    return vertices, np.asarray(tris, dtype=np.int64)


def check_closed(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Raise unless every edge is shared by exactly two faces in opposite directions (a closed,
    consistently oriented surface); return the enclosed volume (m^3, > 0: faces point out)."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    directed = {tuple(e) for e in edges.tolist()}
    if len(directed) != len(edges) or any((b, a) not in directed for a, b in directed):
        raise AssertionError("the mountain mesh is not closed and consistently oriented")
    p = vertices[triangles]
    volume = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    if volume <= 0:
        raise AssertionError(f"the mountain mesh faces inward (volume {volume})")
    return float(volume)


def write_mountain():
    vertices, triangles = mountain_mesh()
    volume = check_closed(vertices, triangles)
    out = HERE / "mountain.obj"
    lines = ["# simcore mountain: scenes/assets/make_assets.py (closed heightfield solid, Z up, meters)",
             "o mountain"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}: {len(vertices)} vertices, {len(triangles)} triangles, volume {volume:.4f} m^3, "
          f"peak {vertices[:, 2].max():.3f} m")


ASSETS = {"horse": write_horse, "mountain": write_mountain}


def main(names=()):
    for name in names or ASSETS:
        if name not in ASSETS:
            raise SystemExit(f"unknown asset {name!r}; choose from {', '.join(ASSETS)}")
        ASSETS[name]()


if __name__ == "__main__":
    main(sys.argv[1:])
