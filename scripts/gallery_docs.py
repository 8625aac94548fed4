"""Write docs/gallery.md and docs/images/gallery/ from a ``simcore gallery`` run.

    python scripts/gallery_docs.py DIR [--registry scenes/gallery.toml] [--doc docs/gallery.md]
                                   [--images docs/images/gallery]

copies the PNGs that ``DIR/gallery.json`` lists into the images folder and writes the page:
the entries of the registry grouped by Table 1 and by figure (Figs. 12-15), each with its
images and the parameters that made them, taken from the index (scale, grid, particles at the
frame, thresholds, frames, bake and render seconds). Entries the run did not render are
listed as such. The images are copied as they are: render them at the size the docs want.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from simcore.scene.gallery_registry import GALLERY, load_gallery  # noqa: E402

FIGURES = {"fig12": "Fig. 12: the transition thresholds (Table 2) on one throw",
           "fig13": "Fig. 13: Interaction 1 with APIC, FLIP and PIC",
           "fig14": "Fig. 14: the ablation of the dust phases",
           "fig15": "Fig. 15: the ablation of the wet phases"}

INTRO = """# The gallery: Table 1 and Figs. 12-15, rendered

Every scene of the paper's Table 1 and of its comparison figures 12-15, baked by `simcore
bake` and rendered through the Blender add-on (the dust cloud as the add-on's Volume object,
grains and dust particles as its point clouds, the liquid as its surface mesh), with a fixed
camera and sun per scene. The registry is `scenes/gallery.toml`: one `[[scene]]` per entry,
with the scene file, the figure, the scale that bakes it in minutes on 2 CPU cores
(`cpu_scale`), the frames, and its `[scene.render]` table (camera, target, lens, still
frames, look). The numbers under each image are those of the run that made it (from
`gallery.json`): the bake's time is the frames' `wall_seconds` of its `stats.jsonl` summed
("of simulation") and the bake process's wall time ("in all": Taichi's start-up and kernel
compilation included); the render's is Blender's for that still, Cycles on the CPU. They were
measured on 2 CPU cores shared with other work, so they are upper bounds.

## Reproduce

```sh
simcore gallery all --out /tmp/gallery --resolution {width}x{height} --samples {samples}
python scripts/gallery_docs.py /tmp/gallery          # this page and docs/images/gallery/
```

`simcore gallery table1` (or `fig12` .. `fig15`, or entry names) renders a part. Each entry
is baked into `DIR/NAME` with `simcore bake SCENE --out DIR/NAME --scale S --frames 1-N`, and
a second run over the same folder skips the bakes it already holds (same scene file and
scale), so changing a camera costs only the render. The stills are `DIR/NAME/NAME_FFFF.png`,
the index `DIR/gallery.json`.

**At the paper's scale.** The scene files are at the paper's resolution and particle count;
the gallery bakes them at each entry's `cpu_scale` (the cells per axis times the scale,
the particles about times its cube) unless told otherwise. `simcore gallery all --paper-scale
--out /data/gallery` bakes at scale 1 (on CUDA when there is one: the scenes' `arch` is
`auto`), and `--scale S` at any other.

**The `[scene.render]` keys** (simcore/scene/gallery_registry.py checks them; a bad one is refused before
anything runs): `camera` and `target` ([x, y, z] in meters; neither: a 3/4 view from -Y
framing the domain), `lens` (mm, 35 by default), `stills` (frames, default the last),
`dust_density` (the dust volume's Density, m²/kg, 100), `dust_color`, `radius_scale` (1),
`liquid_color` (an opaque glossy liquid surface for mud and concrete; default the add-on's
clear water), `floor` (true), `box` (the domain's wireframe, false), `exposure` (stops, 0).
The renderer is `scenes/render_gallery.py`; the stage it shares with `scenes/render_preview.py`
is `scenes/render_stage.py`.
"""


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="the --out folder of a simcore gallery run")
    parser.add_argument("--registry", type=Path, default=GALLERY)
    parser.add_argument("--doc", type=Path, default=ROOT / "docs" / "gallery.md")
    parser.add_argument("--images", type=Path, default=ROOT / "docs" / "images" / "gallery")
    return parser.parse_args(argv)


def thresholds(values: dict | None) -> str:
    if not values:
        return "off"
    return ", ".join("off" if values.get(k) is None else f"{values[k]:g}" for k in ("u_max", "u_rel", "rho_th",
                                                                                   "u_min"))


def particles(image: dict) -> str:
    counts = image.get("counts", {})
    parts = [f"{counts[k]:,} {label}" for k, label in (("granular", "grains"), ("dust_particles", "dust"),
                                                      ("liquid", "liquid")) if counts.get(k)]
    return f"{image['particles']:,}" + (f" ({', '.join(parts)})" if len(parts) > 1 else "")


def entry_section(entry, images: list[dict], link: str) -> list[str]:
    """An entry's heading, images and parameter table (or a note that it was not rendered)."""
    title = f"{entry.table1.title}: " if entry.table1 else ""
    lines = [f"### {title}{entry.figure} (`{entry.name}`)", "", entry.caption, ""]
    if entry.table1:
        row = entry.table1
        lines += [f"The paper: grid {'x'.join(map(str, row.grid))}, {row.particles:,} particles, "
                  f"{row.ms_per_frame:g} ms a frame on a GTX 1080.", ""]
    if not images:
        return lines + ["*Not rendered in this run.*", ""]
    lines.append(" ".join(f"![{entry.name}, frame {i['frame']}]({link}/{Path(i['image']).name})" for i in images))
    first = images[0]
    bake = (f"{first['bake_seconds']:.0f} s of simulation" if first.get("bake_seconds") is not None else "?") + (
        f", {first['bake_process_seconds']:.0f} s in all" if first.get("bake_process_seconds") else "")
    lines += ["", f"`{first['scene']}` at scale {first['scale']:g}: grid {'x'.join(map(str, first['grid']))}, "
                  f"frames 1-{first['frames']}, thresholds (u_max, u_rel, rho_th, u_min) "
                  f"{thresholds(first.get('thresholds'))}; bake {bake} ({first.get('arch') or '?'}).", "",
              "| frame | particles | render |", "| --- | --- | --- |"]
    lines += [f"| {i['frame']} | {particles(i)} | {i['render_seconds']:.0f} s at {i['resolution'][0]}x"
              f"{i['resolution'][1]}, {i['samples']} samples |" for i in images]
    return lines + [""]


def main(argv=None) -> int:
    args = parse_args(argv)
    index = json.loads((args.run / "gallery.json").read_text(encoding="utf-8"))["images"]
    entries = load_gallery(args.registry)
    args.images.mkdir(parents=True, exist_ok=True)
    for image in index:
        shutil.copyfile(args.run / image["image"], args.images / Path(image["image"]).name)
    by_entry = {e.name: sorted((i for i in index if i["entry"] == e.name), key=lambda i: i["frame"])
                for e in entries}
    first = index[0] if index else {"resolution": [480, 270], "samples": 16}
    lines = [INTRO.format(width=first["resolution"][0], height=first["resolution"][1], samples=first["samples"])]
    link = Path("images") / args.images.relative_to(args.doc.parent / "images") if args.images.is_relative_to(
        args.doc.parent / "images") else args.images
    lines += ["## Table 1", ""]
    for entry in (e for e in entries if e.table1):
        lines += entry_section(entry, by_entry[entry.name], link.as_posix())
    for key, heading in FIGURES.items():
        members = [e for e in entries if key in e.sets]
        if not members:
            continue
        lines += [f"## {heading}", ""]
        for entry in members:
            lines += entry_section(entry, by_entry[entry.name], link.as_posix())
    others = [e for e in entries if not e.table1 and not set(e.sets) & set(FIGURES)]
    if others:
        lines += ["## Other entries", ""]
        for entry in others:
            lines += entry_section(entry, by_entry[entry.name], link.as_posix())
    args.doc.write_text("\n".join(lines).rstrip("\n") + "\n", encoding="utf-8")
    print(f"{args.doc}: {len(index)} images of {sum(1 for e in entries if by_entry[e.name])} entries")
    return 0


if __name__ == "__main__":
    sys.exit(main())
