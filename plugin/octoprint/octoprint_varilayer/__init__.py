"""OctoPrint plugin: regrade every uploaded G-code file with varilayer.

The ``octoprint.filemanager.preprocessor`` hook sees each upload before it is
stored. The upload is streamed to a temporary file (never held in memory),
``varilayer regrade`` writes the regraded copy next to it, and OctoPrint stores
that copy. When the regrade fails the upload is stored exactly as it came,
the reason goes to ``octoprint.log`` and the web UI shows a notification.
"""

import os
import shlex
import shutil
import subprocess
import tempfile

import octoprint.filemanager
import octoprint.filemanager.util
import octoprint.plugin

# A regrade of a 50 MB file takes well under a second; a minute means
# something is wrong (a wrong binary waiting on stdin, say).
REGRADE_TIMEOUT_S = 60
COPY_CHUNK = 1 << 20


class RegradeFailed(Exception):
    """varilayer could not regrade the upload (the reason is the message)."""


def regrade_command(binary, z_step, z_steps_per_mm, extra_args, source, target):
    """The argument list of ``varilayer regrade`` for one file.

    ``z_steps_per_mm`` wins when set; with neither, varilayer uses the file's
    own ``; z_step =`` line (SuperSlicer writes it).
    """
    cmd = [binary, "regrade"]
    if z_steps_per_mm:
        cmd += ["--z-steps-per-mm", repr(float(z_steps_per_mm))]
    elif z_step:
        cmd += ["--z-step", repr(float(z_step))]
    cmd += shlex.split(extra_args or "")
    cmd += [source, "-o", target]
    return cmd


def positive(value):
    """The setting as a positive float, or None when empty or not a number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if v > 0 else None


class VarilayerPlugin(
    octoprint.plugin.SettingsPlugin,
    octoprint.plugin.TemplatePlugin,
    octoprint.plugin.AssetPlugin,
):
    # -- settings dialog ---------------------------------------------------

    def get_settings_defaults(self):
        return {
            "enabled": True,
            # A full step of an 8 mm lead screw on a 200-step motor.
            "z_step": 0.04,
            "z_steps_per_mm": None,
            "binary": "varilayer",
            "extra_args": "",
        }

    def get_template_configs(self):
        return [{"type": "settings", "custom_bindings": False}]

    def get_assets(self):
        return {"js": ["js/varilayer.js"]}

    def is_template_autoescaped(self):
        return True

    # -- the upload hook -----------------------------------------------------

    def preprocess(
        self,
        path,
        file_object,
        links=None,
        printer_profile=None,
        allow_overwrite=False,
        *args,
        **kwargs
    ):
        if not self._settings.get_boolean(["enabled"]):
            return file_object
        if not octoprint.filemanager.valid_file_type(path, type="gcode"):
            return file_object
        name = file_object.filename
        source, made_source = self._on_disk(file_object)
        # In the system's temporary folder, never next to the source: that
        # may be OctoPrint's watched folder, which would take it as an upload.
        fd, target = tempfile.mkstemp(prefix="varilayer-", suffix=".tmp")
        os.close(fd)
        try:
            summary = self._regrade(source, target)
        except RegradeFailed as e:
            os.unlink(target)
            self._logger.error("could not regrade %s, stored it unchanged: %s", name, e)
            self._plugin_manager.send_plugin_message(
                self._identifier,
                {"type": "regrade_failed", "file": name, "reason": str(e)},
            )
            if made_source:
                # The upload stream is spent: store the copy, which is the
                # upload byte for byte.
                return octoprint.filemanager.util.DiskFileWrapper(name, source)
            return file_object
        if made_source:
            os.unlink(source)
        self._logger.info("%s: %s", name, summary)
        return octoprint.filemanager.util.DiskFileWrapper(name, target)

    def _on_disk(self, file_object):
        """The upload's path on disk, copying a stream to a temporary file in
        chunks. Returns (path, whether we made the file)."""
        if isinstance(file_object, octoprint.filemanager.util.DiskFileWrapper):
            return file_object.path, False
        fd, path = tempfile.mkstemp(prefix="varilayer-upload-", suffix=".tmp")
        with os.fdopen(fd, "wb") as out:
            shutil.copyfileobj(file_object.stream(), out, COPY_CHUNK)
        return path, True

    def _regrade(self, source, target):
        cmd = regrade_command(
            self._settings.get(["binary"]) or "varilayer",
            positive(self._settings.get(["z_step"])),
            positive(self._settings.get(["z_steps_per_mm"])),
            self._settings.get(["extra_args"]),
            source,
            target,
        )
        try:
            done = subprocess.run(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                timeout=REGRADE_TIMEOUT_S,
            )
        except (OSError, subprocess.SubprocessError) as e:
            raise RegradeFailed("cannot run {}: {}".format(cmd[0], e))
        err = done.stderr.decode("utf-8", "replace").strip()
        # varilayer's lines start with its name; the logger already says it.
        err = "\n".join(
            line[len("varilayer: ") :] if line.startswith("varilayer: ") else line
            for line in err.splitlines()
        )
        if done.returncode != 0:
            reason = err.splitlines()[-1] if err else "no message"
            raise RegradeFailed(
                "{} exited with {}: {}".format(cmd[0], done.returncode, reason)
            )
        return err


__plugin_name__ = "Varilayer"
__plugin_description__ = "Regrades uploaded G-code onto the printer's Z step (varilayer regrade)."
__plugin_pythoncompat__ = ">=3.7,<4"
__plugin_implementation__ = VarilayerPlugin()
__plugin_hooks__ = {
    "octoprint.filemanager.preprocessor": __plugin_implementation__.preprocess
}
