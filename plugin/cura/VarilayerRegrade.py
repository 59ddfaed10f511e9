# VarilayerRegrade: a Cura post-processing script that puts every layer of the
# sliced G-code on a Z lattice (a multiple of your Z motor's step) by running
# the `varilayer` binary.
#
# Install: copy this file into <Cura config folder>/scripts/ (Help > Show
# Configuration Folder in Cura; on Linux ~/.local/share/cura/<version>/scripts,
# on Windows %APPDATA%\cura\<version>\scripts, on macOS
# ~/Library/Application Support/cura/<version>/scripts), restart Cura, then
# Extensions > Post Processing > Modify G-Code > Add a script > "Varilayer
# regrade".
#
# Cura hands a post-processing script its G-code as a list of text chunks
# (header, start code, one chunk per layer, end code) and expects a list back;
# its preview and time estimate index that list by layer. So the chunks are
# joined with unique marker lines, regraded in one run (layer heights depend on
# their neighbours), and split back at the markers: the result has exactly the
# same number of chunks with the same boundaries.
#
# Licensed like varilayer (MIT OR Apache-2.0). The `Script` base class it
# derives from is Cura's (AGPL-3.0), loaded by Cura at run time.

import os
import shutil
import subprocess
import tempfile
import uuid
from typing import List, Optional, Tuple

from ..Script import Script

try:  # Cura's log; absent when the module is used outside Cura.
    from UM.Logger import Logger
except ImportError:  # pragma: no cover
    Logger = None


class VarilayerError(RuntimeError):
    """The regrade failed; Cura logs this and keeps the G-code unchanged."""


def notify(text: str) -> None:
    """Shows `text` in Cura's message area; best effort (Cura itself only
    writes a script's exception to cura.log)."""
    try:
        from UM.Message import Message

        Message(text, title="Varilayer regrade").show()
    except Exception:  # no GUI (tests, command line): the exception still says why
        pass


def find_varilayer(setting: str) -> Optional[str]:
    """Where the binary is: the script's setting, then $VARILAYER, then PATH,
    then the usual `cargo install` location."""
    for candidate in (setting.strip(), os.environ.get("VARILAYER", "").strip()):
        if candidate:
            return candidate
    found = shutil.which("varilayer")
    if found:
        return found
    cargo = os.path.join(os.path.expanduser("~"), ".cargo", "bin", "varilayer")
    for path in (cargo, cargo + ".exe"):
        if os.path.isfile(path):
            return path
    return None


def join_chunks(data: List[str], marker: str) -> Tuple[str, List[bool]]:
    """One text with a marker line between chunks. Chunks that do not end in a
    newline get one (remembered, and removed again when splitting)."""
    added = []
    pieces = []
    for chunk in data:
        if chunk.endswith("\n"):
            pieces.append(chunk)
            added.append(False)
        else:
            pieces.append(chunk + "\n")
            added.append(True)
    return (marker + "\n").join(pieces), added


def split_chunks(text: str, marker: str, added: List[bool]) -> List[str]:
    """Undoes `join_chunks` on the regraded text."""
    chunks = [[]]
    for line in text.splitlines(keepends=True):
        if line.rstrip("\r\n") == marker:
            chunks.append([])
        else:
            chunks[-1].append(line)
    if len(chunks) != len(added):
        raise VarilayerError(
            "varilayer returned {} G-code chunks instead of {}: a marker line was "
            "lost; the G-code is left unchanged".format(len(chunks), len(added))
        )
    out = []
    for lines, strip in zip(chunks, added):
        chunk = "".join(lines)
        if strip and chunk.endswith("\n"):
            chunk = chunk[:-1]
        out.append(chunk)
    return out


def regrade_text(text: str, exe: str, z_step: float, extra: List[str], timeout: float) -> str:
    """Runs `varilayer regrade --z-step S FILE` in place on a temporary copy
    (the same command line as the PrusaSlicer hook) and returns the result."""
    fd, path = tempfile.mkstemp(prefix="varilayer-cura-", suffix=".gcode")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        cmd = [exe, "regrade", "--z-step", repr(float(z_step))] + extra + [path]
        try:
            # No console window flashing up on Windows.
            flags = {"creationflags": 0x08000000} if os.name == "nt" else {}
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **flags)
        except FileNotFoundError:
            raise VarilayerError(
                "varilayer was not found at '{}': set 'varilayer binary' in the "
                "script's settings or put varilayer on PATH".format(exe)
            )
        except subprocess.TimeoutExpired:
            raise VarilayerError("varilayer took longer than {} s; the G-code is left unchanged".format(timeout))
        if run.returncode != 0:
            raise VarilayerError(
                "varilayer regrade failed (exit {}): {}".format(
                    run.returncode, (run.stderr or run.stdout).strip() or "no message"
                )
            )
        with open(path, encoding="utf-8", newline="") as f:
            return f.read()
    finally:
        try:
            os.remove(path)
        except OSError:
            pass


class VarilayerRegrade(Script):
    """Cura post-processing script: regrade layer Z to a lattice with varilayer."""

    def getSettingDataString(self) -> str:
        return """{
            "name": "Varilayer regrade (Z step lattice)",
            "key": "VarilayerRegrade",
            "metadata": {},
            "version": 2,
            "settings": {
                "z_step": {
                    "label": "Z step",
                    "description": "Every layer top is moved to a multiple of this height (for example one full step of the Z motor: 8 mm lead / 200 steps = 0.04 mm), with extrusion scaled to the new layer heights.",
                    "unit": "mm",
                    "type": "float",
                    "default_value": 0.04,
                    "minimum_value": "0.0001",
                    "maximum_value_warning": "0.2"
                },
                "varilayer_path": {
                    "label": "varilayer binary",
                    "description": "Full path of the varilayer program. Empty: the VARILAYER environment variable, then PATH, then ~/.cargo/bin.",
                    "type": "str",
                    "default_value": ""
                },
                "extra_args": {
                    "label": "Extra arguments",
                    "description": "More options for 'varilayer regrade', separated by spaces.",
                    "type": "str",
                    "default_value": ""
                }
            }
        }"""

    def execute(self, data: List[str]) -> List[str]:
        if not data:
            return data
        z_step = float(self.getSettingValueByKey("z_step"))
        exe = find_varilayer(self.getSettingValueByKey("varilayer_path") or "")
        if exe is None:
            message = (
                "varilayer was not found: set 'varilayer binary' in the script's "
                "settings, set VARILAYER, or put varilayer on PATH"
            )
            notify(message)
            raise VarilayerError(message)
        extra = (self.getSettingValueByKey("extra_args") or "").split()
        marker = ";VARILAYER_CHUNK " + uuid.uuid4().hex
        text, added = join_chunks(data, marker)
        try:
            regraded = regrade_text(text, exe, z_step, extra, timeout=600)
            result = split_chunks(regraded, marker, added)
        except VarilayerError as e:
            notify(str(e) + " The G-code was saved without regrading.")
            raise
        if Logger is not None:
            Logger.log("i", "VarilayerRegrade: %d chunks regraded to a %s mm lattice", len(result), z_step)
        return result
