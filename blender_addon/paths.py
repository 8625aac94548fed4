"""Where a domain's cache lives.

The cache folder is a path as Blender writes it: ``//`` means the .blend file's folder.
An unsaved file has no folder, so such a path falls back to a folder under the system's
temporary directory, named after the domain (and said so in the panel).
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import bpy


def is_temporary(setting: str) -> bool:
    """Whether ``setting`` (a cache path) resolves to the temporary fallback."""
    return not setting.strip() or (setting.startswith("//") and not bpy.data.filepath)


def cache_folder(domain) -> Path:
    """The absolute cache folder of the domain object ``domain``."""
    setting = domain.simcore.domain.cache_directory
    if is_temporary(setting):
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", domain.name).strip("._") or "domain"
        return Path(tempfile.gettempdir()) / "simcore" / safe
    return Path(bpy.path.abspath(setting)).resolve()


def blend_relative(folder: Path, setting: str) -> str:
    """The folder as the loaded objects store it: ``//``-relative when the user's setting is,
    so that the .blend and its cache can move together (to a render farm, say)."""
    if setting.startswith("//") and bpy.data.filepath:
        return bpy.path.relpath(str(folder)).replace("\\", "/")
    return folder.as_posix()
