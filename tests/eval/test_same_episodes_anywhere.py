"""The same seed gives the same episodes whichever CPU kernels run them: the motion episodes
of the pin sweep (every task, the grasp tasks included, the reference controller and the
literal answerer) run in a fresh process under three OpenBLAS kernels and with NumPy's
AVX-512 dispatch switched off, and each record equals the golden one field for field
(floats to a relative 1e-9).

Contact amplifies a last-bit difference: before the arm's solve left NumPy's BLAS
(:mod:`recovlm.numerics`), grasp-1d's in-hand tilt was 1.0374 under SkylakeX, 1.0316 under
Haswell and 1.0315 under Sandybridge for one seed.
"""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.eval.test_pin_episodes import CONFIG, GOLDEN, _order, _strip, first_difference

#: name -> the environment that picks the kernels, and the CPU flag each needs to run at all
VARIANTS = {
    "openblas-haswell": ({"OPENBLAS_CORETYPE": "Haswell"}, "avx2"),
    "openblas-skylakex": ({"OPENBLAS_CORETYPE": "SkylakeX"}, "avx512f"),
    "openblas-sandybridge": ({"OPENBLAS_CORETYPE": "Sandybridge"}, "avx"),
    # NumPy's own dispatch: no AVX-512 (its SVML arctan2, tan, exp... differ from AVX2's)
    "numpy-avx2": ({"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}, "avx2"),
}


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8")
    except OSError:
        return set()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return set(line.split(":", 1)[-1].split())


def _motion_config(tmp_path: Path) -> Path:
    """The pin sweep without its task-level group, one episode a cell."""
    config = yaml.safe_load(CONFIG.read_text(encoding="utf-8"))
    config["groups"] = [g for g in config["groups"] if g["name"] != "tasklevel"]
    config["episodes"] = 1
    path = tmp_path / "pin_motion.yaml"
    path.write_text(yaml.safe_dump(config), encoding="utf-8")
    return path


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_the_pin_episodes_are_the_same_under_every_kernel(variant, tmp_path):
    env_vars, needs = VARIANTS[variant]
    flags = _cpu_flags()
    if flags and needs not in flags:
        pytest.skip(f"this CPU lacks {needs}: {variant}'s kernels cannot run here")
    env = {**os.environ, **env_vars}
    out = tmp_path / "pin"
    proc = subprocess.run([sys.executable, "-m", "recovlm", "bench", str(_motion_config(tmp_path)),
                           "--out", str(out), "--workers", "1"],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    want = json.loads(gzip.decompress(GOLDEN.read_bytes()))
    cells = sorted(p.parent.name for p in out.glob("*/episodes.jsonl"))
    motion_cells = [c for c in want if not c.startswith(("lego-pick", "lego-place"))]
    assert cells == sorted(motion_cells) and len(cells) >= 14
    assert any(c.startswith("grasp-") for c in cells)
    for cell in cells:
        rows = [json.loads(line) for line in
                (out / cell / "episodes.jsonl").read_text(encoding="utf-8").splitlines()]
        got = [_strip(r, "\0") for r in sorted(rows, key=_order)]  # no trial paths here
        diff = first_difference(got, want[cell][:1], cell, rel_tol=1e-9)
        assert diff is None, f"{variant} gives other episodes: {diff}"
    # the run says which kernels ran it
    provenance = json.loads((out / cells[0] / "run.json").read_text(encoding="utf-8"))["provenance"]
    if "OPENBLAS_CORETYPE" in env_vars:
        assert provenance["blas"]["coretype"].lower() == env_vars["OPENBLAS_CORETYPE"].lower()
    else:
        assert "X86_V4" not in provenance["numpy"]["cpu_features"].split()
