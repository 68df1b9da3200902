"""The shared pipeline's numba kernels are cached in raybench's cache folder, not beside the
source, also when harness.pipeline is imported before any renderer (raybench render, warmup)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


def test_pipeline_kernels_cache_in_the_user_cache_folder_when_imported_first(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["RAYBENCH_CACHE"] = str(tmp_path / "cache")
    code = ("import json, harness.pipeline as p; "
            "print(json.dumps([p._tri_frames._cache._cache_path, p._shade_kernel._cache._cache_path]))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[2], check=True)
    paths = json.loads(out.stdout.strip().splitlines()[-1])
    for p in paths:
        assert Path(p).is_relative_to(tmp_path / "cache" / "numba"), p
