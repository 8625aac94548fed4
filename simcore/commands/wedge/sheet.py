"""The wedge's contact sheet: one frame of every variant, side by side, each labelled with its
values.

Each variant's frames are rendered as ``simcore gallery`` renders its stills: in a Blender
process (``scenes/render_gallery.py``) that loads the cache through the add-on, with the
gallery's default look (a 3/4 view from -Y framing the domain, its floor, sun and sky).
The tiles (``DIR/tiles/NAME_FFFF.png``) are then laid out on a grid, a label strip under
each, into ``DIR/sheet_FFFF.png``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from simcore.commands.gallery import RENDERER, RESULT_MARKER, last_line
from simcore.commands.wedge.variants import Variant
from simcore.scene.gallery_registry import RENDER_DEFAULTS

LABEL_HEIGHT = 22  # px of the strip under each tile
BACKGROUND, LABEL_INK = (255, 255, 255), (20, 20, 20)


class SheetError(RuntimeError):
    """A variant that could not be rendered (one line)."""


@dataclass(frozen=True)
class Tile:
    variant: Variant
    image: Path


def tile_path(out: Path, variant: Variant, frame: int) -> Path:
    return out / "tiles" / f"{variant.name}_{frame:04d}.png"


def render_tiles(out: Path, variant: Variant, frames: list[int], resolution: tuple[int, int],
                 samples: int) -> list[Path]:
    """Render ``frames`` of the variant's cache in one Blender process; the tiles' paths."""
    outputs = [tile_path(out, variant, frame).resolve() for frame in frames]
    request = {"cache": str(variant.cache.resolve()), "resolution": list(resolution), "samples": samples,
               "render": dict(RENDER_DEFAULTS),
               "stills": [{"frame": f, "output": str(o)} for f, o in zip(frames, outputs)]}
    proc = subprocess.run([sys.executable, str(RENDERER), json.dumps(request)], capture_output=True, text=True)
    if proc.returncode != 0 or not any(line.startswith(RESULT_MARKER) for line in proc.stdout.splitlines()):
        reason = last_line(proc.stderr, "render_gallery: error: ") or f"exit status {proc.returncode}"
        raise SheetError(f"{variant.name}: the render failed: {reason}")
    return outputs


def compose(tiles: list[Tile], output: Path, title: str) -> dict:
    """Lay ``tiles`` out on a grid (as square as it gets), a label under each and ``title`` on
    top; write ``output``; return its record for wedge.json (each tile's box, x0 y0 x1 y1)."""
    from PIL import Image, ImageDraw, ImageFont

    images = [Image.open(tile.image).convert("RGB") for tile in tiles]
    width, height = images[0].size
    columns = math.ceil(math.sqrt(len(tiles)))
    rows = math.ceil(len(tiles) / columns)
    cell = (width, height + LABEL_HEIGHT)
    sheet = Image.new("RGB", (columns * cell[0], LABEL_HEIGHT + rows * cell[1]), BACKGROUND)
    draw = ImageDraw.Draw(sheet)

    def fitting(text: str, room: int):
        """The default font at the largest size (at most 0.6 of the strip) at which ``text`` fits."""
        size = LABEL_HEIGHT * 0.6
        while size > 6 and draw.textlength(text, font=ImageFont.load_default(size=size)) > room - 12:
            size -= 0.5
        return ImageFont.load_default(size=size)

    draw.text((6, LABEL_HEIGHT // 2), title, fill=LABEL_INK, font=fitting(title, sheet.width), anchor="lm")
    boxes = []
    for index, (tile, image) in enumerate(zip(tiles, images)):
        x0 = (index % columns) * cell[0]
        y0 = LABEL_HEIGHT + (index // columns) * cell[1]
        sheet.paste(image.resize((width, height)), (x0, y0))
        label = tile.variant.label()
        draw.text((x0 + 6, y0 + height + LABEL_HEIGHT // 2), label, fill=LABEL_INK, font=fitting(label, width),
                  anchor="lm")
        boxes.append({"variant": tile.variant.name, "label": label, "image": [x0, y0, x0 + width, y0 + height],
                      "label_box": [x0, y0 + height, x0 + width, y0 + cell[1]]})
    output.parent.mkdir(parents=True, exist_ok=True)
    partial = output.with_name(output.name + ".partial.png")
    sheet.save(partial)
    partial.replace(output)
    return {"image": output.name, "tiles": boxes}
