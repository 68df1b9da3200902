"""Image grids of a report: each scene's images side by side with their FLIP maps, copied
beside the HTML."""
from __future__ import annotations

import hashlib
import math
import shutil
from pathlib import Path

import pandas as pd

from harness.publish.paper import scene_title, table2_rows
from harness.publish.tables import OK, Machine, order_scenes, order_variants, slug, fmt


def image_grids(df: pd.DataFrame, machines: dict[str, Machine], out_dir: Path,
                published: Path | None = None) -> list[dict]:
    """Per scene: one tile per (variant, machine) with its image and FLIP map, copied to images/.

    ``published``: the images of the report this one replaces. Where a cell's file is not in its
    store (published stores ship without images) but that folder has it under the same name,
    that copy is kept, so a report regenerated from a published store keeps its image grid."""
    t2 = table2_rows(df)
    img_dir = out_dir / "images"
    grids = []
    several = len(machines) > 1
    for scene in order_scenes(t2):
        sdf = t2[t2["scene"] == scene]
        refs = set(sdf.loc[sdf["role"] == "reference", "variant"]) if "role" in sdf else set()
        tiles = []
        # The reference first: every FLIP map in the row is measured against it.
        for v in sorted(order_variants(sdf), key=lambda v: v not in refs):
            for m in machines:
                hit = sdf[(sdf["variant"] == v) & (sdf["machine_key"] == m)]
                if hit.empty:
                    continue
                r = hit.iloc[-1]
                tile = {"label": v + (f" @ {m}" if several else ""), "status": r["status"],
                        "error": str(r.get("error") or ""), "image": None, "flip": None, "missing": [],
                        "reference": r.get("role") == "reference",
                        "stats": (f"PSNR {fmt(r.get('psnr'))} dB · FLIP {fmt(r.get('flip_mean'))}"
                                  if r["status"] == OK else "")}
                for key, col in (("image", "image"), ("flip", "flip_map")):
                    rel = r.get(col)
                    if rel is None or (isinstance(rel, float) and math.isnan(rel)) or not str(rel):
                        continue
                    src = Path(r["store_dir"]) / str(rel)
                    full = f"{m}_{scene}_{v}"
                    # Slugs are cut for readability; the hash keeps long labels from colliding.
                    digest = hashlib.sha1(full.encode()).hexdigest()[:8]
                    name = f"{slug(full)[:60]}-{digest}_{key}{src.suffix}"
                    if not src.is_file() and published is not None and (published / name).is_file():
                        src = published / name
                    if not src.is_file():
                        tile["missing"].append(f"{col} {rel} not found in {r['store']}")
                        continue
                    img_dir.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src, img_dir / name)
                    tile[key] = f"images/{name}"
                tiles.append(tile)
        grids.append({"scene": scene, "title": scene_title(scene, df), "tiles": tiles})
    return grids
