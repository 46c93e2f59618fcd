"""Write ``outputs/data/jspsych/``: jsPsych and the plugins a study's experiment pages use, so
the pages run from disk with no network (``outputs.exports`` copies the folder into every
study's ``exports/jspsych/``).

Each package is fetched with ``npm pack NAME@VERSION`` (the pinned versions below; npm checks
the tarball against the registry's integrity, and this script against the one pinned here),
and its browser build (``dist/index.browser.min.js``) is copied under a readable name.
``jspsych.css`` is jsPsych's ``css/jspsych.css`` less its ``@font-face`` rules: the
distribution embeds the Open Sans font (SIL Open Font License) as base64, 465 kB of the
475 kB; without it the pages fall back to the system's sans-serif, as jsPsych's own
``font-family`` list says. ``VERSIONS.json`` records each package's version, tarball
integrity and the SHA-256 of every file written. ``LICENSE.txt`` and ``README.md`` in that
folder are kept by hand: update them when a version changes.

Run ``python tools/vendor_jspsych.py`` (needs ``npm``; ``--out`` to write elsewhere).
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (npm package, version, tarball integrity, the file it becomes)
PACKAGES = (
    ("jspsych", "8.3.0",
     "sha512-UrwSVG14v8oRX6WFQ1L6uuGT0G7KgRDSH48iKIVIQI+yMRGAlvg+tEUNFKe/1xZxgk3kZiZ5xP0AnpPqPj1zkg==",
     "jspsych.js"),
    ("@jspsych/plugin-preload", "2.1.0",
     "sha512-tQUViQQNK5RXc+sYjNyV1NKl8gt9Wl+sZ55kpW1eEn9I84WCSBtjPDthr7WxGMZeK+E/ybYucWMVcIwlncaHAg==",
     "plugin-preload.js"),
    ("@jspsych/plugin-html-keyboard-response", "2.2.0",
     "sha512-xuNbZH4QNuERMIg2+tHZ0KDpn/TZFXjmUa23zSl2iEmNGp1DNMhOZGlzR4lyavcFeq5qudpr3ZS4AlrlMS0Gdg==",
     "plugin-html-keyboard-response.js"),
    ("@jspsych/plugin-image-keyboard-response", "2.2.0",
     "sha512-vEzJB8p8yyvHW8iPY0l6r+vA6p7TAyMKUBPSYXfPRFjb7noePmdSuPCSvPR3DRtuWlYOWn2CjDo6LU6VyTKdpg==",
     "plugin-image-keyboard-response.js"),
    ("@jspsych/plugin-image-button-response", "2.2.0",
     "sha512-Hw1FW/6G8YzOtbBAYV6PCed/5vNL6CHDLJOST/m/PGEoGadqGyaC62soeRdYZy4kGwKjsoAyHmj1FXSJSsukyg==",
     "plugin-image-button-response.js"),
    ("@jspsych/plugin-video-keyboard-response", "2.2.0",
     "sha512-1ckE3rjfUfqf4AVNFr6/v23NDvfyKuy2LKRTwi15VTR+zPbPcRnmYQ6VlHlL/2zdI3fBGPayst4Twb+LHYPCOg==",
     "plugin-video-keyboard-response.js"),
    ("@jspsych/plugin-video-button-response", "2.1.1",
     "sha512-UqapyxGqqNXi4kXFXOW8ad/3xuPyYyTGkTGfkhDcEljntH9R5CUp4OnErqhgCtJ7RvA0/gRgxUxJHglZqdEsrQ==",
     "plugin-video-button-response.js"),
)

#: An ``@font-face { ... }`` rule (they hold no nested braces).
FONT_FACE = re.compile(r"@font-face\s*\{[^}]*\}\s*")


def _integrity(path: Path) -> str:
    return "sha512-" + base64.b64encode(hashlib.sha512(path.read_bytes()).digest()).decode()


def _member(tgz: Path, name: str) -> bytes:
    with tarfile.open(tgz) as tar:
        return tar.extractfile(f"package/{name}").read()


def vendor(out: Path) -> dict:
    """Fetch the pinned packages and write their browser builds into ``out``; the record
    written to ``out/VERSIONS.json``."""
    out.mkdir(parents=True, exist_ok=True)
    record = {"note": "written by tools/vendor_jspsych.py; each file is the package's "
                      "dist/index.browser.min.js, jspsych.css its css/jspsych.css less the "
                      "embedded @font-face rules", "packages": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, version, integrity, target in PACKAGES:
            got = subprocess.run(["npm", "pack", f"{name}@{version}", "--json",
                                  "--pack-destination", tmp],
                                 check=True, capture_output=True, text=True)
            tgz = Path(tmp) / json.loads(got.stdout)[0]["filename"]
            if _integrity(tgz) != integrity:
                raise SystemExit(f"{name}@{version}: the tarball's integrity is "
                                 f"{_integrity(tgz)}, not the pinned {integrity}")
            files = {target: _member(tgz, "dist/index.browser.min.js")}
            if name == "jspsych":
                css = _member(tgz, "css/jspsych.css").decode("utf-8")
                files["jspsych.css"] = FONT_FACE.sub("", css).encode("utf-8")
            for fname, data in files.items():
                (out / fname).write_bytes(data)
            record["packages"][name] = {
                "version": version, "integrity": integrity,
                "files": {f: hashlib.sha256(d).hexdigest() for f, d in files.items()}}
    (out / "VERSIONS.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "data" / "jspsych")
    args = parser.parse_args(argv)
    record = vendor(args.out)
    for name, info in record["packages"].items():
        print(f"{name}@{info['version']}: {', '.join(info['files'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
