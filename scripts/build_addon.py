"""Build the Blender add-on's extension zip with Blender's own extension builder.

    python scripts/build_addon.py [--output-dir dist]

prints the zip's path (``simcore-VERSION.zip``, from ``blender_addon/blender_manifest.toml``).
Install it with Blender's *Edit > Preferences > Get Extensions > Install from Disk*, or
``blender --command extension install-file -r user_default -e ZIP``. The builder,
``blender_ext.py``, ships inside the ``bpy`` wheel (a dependency of this project); it is
found without importing bpy and run by this Python.

The add-on reads the engine's scene keys from ``blender_addon/scene_schema.json``; the build
refuses a stale one (``python -m simcore.scene.published --write`` rewrites it) and checks
that the zip holds it.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

from simcore.scene import published

ROOT = Path(__file__).resolve().parent.parent
SOURCE = ROOT / "blender_addon"


def extension_builder() -> Path:
    """The ``blender_ext.py`` of the installed bpy wheel."""
    spec = importlib.util.find_spec("bpy")
    roots = list(spec.submodule_search_locations or []) if spec else []
    for root in roots:
        for builder in sorted(Path(root).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py")):
            return builder
    raise SystemExit("build_addon: error: Blender's extension builder was not found; "
                     "install the bpy wheel (pip install bpy==5.0.1)")


def build(output_dir: Path) -> Path:
    """Build the zip into ``output_dir``; return its path."""
    if published.ADDON_SCHEMA in published.stale():
        raise SystemExit(f"build_addon: error: {published.ADDON_SCHEMA.relative_to(ROOT)} is stale; "
                         "run python -m simcore.scene.published --write")
    manifest = tomllib.loads((SOURCE / "blender_manifest.toml").read_text(encoding="utf-8"))
    output = output_dir.resolve() / f"{manifest['id']}-{manifest['version']}.zip"
    output.parent.mkdir(parents=True, exist_ok=True)
    done = subprocess.run([sys.executable, str(extension_builder()), "build", "--source-dir", str(SOURCE),
                           "--output-filepath", str(output)], capture_output=True, text=True)
    if done.returncode != 0 or not output.is_file():
        said = (done.stdout + done.stderr).strip().splitlines()
        raise SystemExit(f"build_addon: error: {said[-1] if said else f'exit status {done.returncode}'}")
    with zipfile.ZipFile(output) as archive:
        if published.ADDON_SCHEMA.name not in archive.namelist():
            raise SystemExit(f"build_addon: error: the zip lacks {published.ADDON_SCHEMA.name}")
    return output


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=ROOT / "dist", help="folder of the zip (default: dist)")
    print(build(parser.parse_args(argv).output_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
