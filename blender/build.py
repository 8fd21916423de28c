"""Builds the Blender extension: the flatskin wheel (pip wheel ./python), the manifest's
`wheels` list, and target/flatskin_blender-VERSION.zip with blender_manifest.toml and the
add-on's __init__.py at its root, the wheel under wheels/. Install the zip in Blender 4.2+ with
Edit > Preferences > Get Extensions > Install from Disk.

    python blender/build.py
"""

import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


def main() -> Path:
    manifest = (HERE / "blender_manifest.toml").read_text()
    version = re.search(r'^version = "([^"]+)"', manifest, re.M).group(1)
    with tempfile.TemporaryDirectory() as wheels:
        subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", wheels, str(REPO / "python")], check=True)
        built = sorted(Path(wheels).glob("flatskin-*.whl"))
        if len(built) != 1:
            raise SystemExit(f"expected one flatskin wheel, pip made {built}")
        wheel = built[0]
        # A wheel built for one platform: the extension is for that platform.
        tag = wheel.stem.split("-")[-1]
        platform = {"x86_64": "x64", "aarch64": "arm64", "arm64": "arm64"}.get(tag.rsplit("_", 1)[-1], "x64")
        system = "linux" if "linux" in tag else "macos" if "macos" in tag else "windows"
        listed = re.sub(
            r"^wheels = \[.*?\]",
            f'wheels = ["./wheels/{wheel.name}"]\nplatforms = ["{system}-{platform}"]',
            manifest,
            flags=re.M | re.S,
        )

        out = REPO / "target" / f"flatskin_blender-{version}.zip"
        out.parent.mkdir(exist_ok=True)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("blender_manifest.toml", listed)
            z.write(HERE / "flatskin_blender" / "__init__.py", "__init__.py")
            z.write(wheel, f"wheels/{wheel.name}")
    print(f"{out}: {out.stat().st_size} bytes ({wheel.name})")
    return out


if __name__ == "__main__":
    main()
