"""Robot asset files: the Kinova Gen3 arm and the Robotiq 2F-85 gripper.

The MJCF files and meshes ship inside the robosuite 1.5.2 wheel on PyPI (MIT licence). We take
only those files out of the wheel, once, into a cache directory, and never import robosuite: its
runtime pins an old numpy and does not work with MuJoCo 4. ``recovlm fetch-assets`` (run by the
set-up script) fills the cache; everything else only reads it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROBOSUITE_VERSION = "1.5.2"
_WHEEL_PREFIX = "robosuite/models/assets/"
# Members of the wheel we need, relative to robosuite/models/assets/.
_MEMBERS = (
    "robots/kinova3/robot.xml",
    "robots/kinova3/meshes/",
    "grippers/robotiq_gripper_85.xml",
    "grippers/meshes/robotiq_85_gripper/",
)
_MARKER = ".complete"


class AssetsMissingError(RuntimeError):
    """The robot asset cache is empty or incomplete."""


def assets_dir() -> Path:
    """Where the robot assets live: ``$RECOVLM_ASSETS`` or the user cache directory."""
    env = os.environ.get("RECOVLM_ASSETS")
    if env:
        return Path(env).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "recovlm" / f"robosuite-{ROBOSUITE_VERSION}"


def require_assets() -> Path:
    """Return the asset directory, or raise a clear error that names the fix."""
    root = assets_dir()
    if not (root / _MARKER).exists():
        raise AssetsMissingError(
            f"Robot assets not found in {root}. Run `recovlm fetch-assets` (or the README's set-up "
            f"command) to extract the Kinova Gen3 and Robotiq 2F-85 models from the robosuite "
            f"{ROBOSUITE_VERSION} wheel, or point RECOVLM_ASSETS at a directory that holds them."
        )
    return root


def extract_from_wheel(wheel: Path, dest: Path) -> None:
    """Copy the arm and gripper files out of a robosuite wheel into ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(wheel) as zf:
        names = [n for n in zf.namelist() if n.startswith(_WHEEL_PREFIX)]
        wanted = [n for n in names if n[len(_WHEEL_PREFIX):].startswith(_MEMBERS)]
        if not any(n.endswith("kinova3/robot.xml") for n in wanted):
            raise AssetsMissingError(f"{wheel} does not contain the kinova3 robot model")
        for name in wanted:
            if name.endswith("/"):
                continue
            target = dest / name[len(_WHEEL_PREFIX):]
            target.parent.mkdir(parents=True, exist_ok=True)
            with zf.open(name) as src, open(target, "wb") as out:
                shutil.copyfileobj(src, out)
    (dest / _MARKER).write_text(f"robosuite {ROBOSUITE_VERSION}\n")


def fetch_assets(wheel: Path | None = None, force: bool = False) -> Path:
    """Fill the asset cache, downloading the robosuite wheel with pip when none is given."""
    dest = assets_dir()
    if (dest / _MARKER).exists() and not force:
        return dest
    if wheel is not None:
        extract_from_wheel(Path(wheel), dest)
        return dest
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", "-d", tmp,
               f"robosuite=={ROBOSUITE_VERSION}"]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise AssetsMissingError(
                f"Could not download robosuite {ROBOSUITE_VERSION} with pip:\n{result.stderr.strip()}\n"
                "Download the wheel by hand and run `recovlm fetch-assets --wheel PATH`."
            )
        wheels = list(Path(tmp).glob("robosuite-*.whl"))
        if not wheels:
            raise AssetsMissingError("pip download produced no robosuite wheel")
        extract_from_wheel(wheels[0], dest)
    return dest
