"""The manifest of a generated folder (synthetic dataset, mesh views, held-out set): reused only when it
was written in the wanted format with the wanted settings."""
from __future__ import annotations

import json
from pathlib import Path


def cached_manifest(root: str | Path, name: str, manifest_format: str, wanted: dict, what: str) -> dict | None:
    """The manifest ``root/name`` (JSON) of a generated folder when its ``format`` is ``manifest_format``
    and its ``settings`` are ``wanted``; None when ``root`` is missing or empty (generate it). With
    another format or other settings a ValueError names ``what``, ``root`` and every difference; a
    non-empty ``root`` without the manifest (an interrupted run) is a FileExistsError. Nothing is
    deleted or regenerated behind the caller's back."""
    root = Path(root)
    path = root / name
    if path.is_file():
        manifest = json.loads(path.read_text())
        stored = {"format": manifest.get("format"), **manifest.get("settings", {})}
        wanted = {"format": manifest_format, **wanted}
        diff = {k: (stored.get(k), v) for k, v in wanted.items() if stored.get(k) != v}
        if diff:
            lines = ", ".join(f"{k}: stored {a!r} vs requested {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"{what} {root} was made with other settings ({lines}); "
                             f"use another root or delete {root} to regenerate")
        return manifest
    if root.exists() and any(root.iterdir()):
        raise FileExistsError(f"{root} is not empty but has no {name} (an interrupted generation?); "
                              f"delete it or pass another root")
    return None
