"""Headless MiniWorld: import it the one way that works without a display, or say what is missing.

pyglet must be told ``headless`` *before* miniworld is imported (``PYOPENGL_PLATFORM=egl`` alone
still asks for an X display). Rendering then goes through EGL on Mesa's software renderer; when
those system libraries are missing the user gets the Debian package names, not a pyglet
traceback.
"""

from __future__ import annotations

import importlib

from entl.errors import EntlError

SYSTEM_PACKAGES = "libegl1 libgl1-mesa-dri"
_MISSING_GL_HINT = (
    "MiniWorld could not open a headless OpenGL context ({detail}). It renders with EGL on Mesa's "
    f"software renderer: install the system packages with `apt-get install -y {SYSTEM_PACKAGES}` "
    "(Debian/Ubuntu) and run again."
)


def import_miniworld():
    """Return the ``miniworld`` module, configured for headless EGL rendering."""
    import pyglet

    pyglet.options["headless"] = True
    try:
        miniworld = importlib.import_module("miniworld")
    except Exception as exc:  # ImportError, OSError or pyglet's own, depending on what is missing
        raise EntlError(_MISSING_GL_HINT.format(detail=f"{type(exc).__name__}: {exc}")) from exc
    from miniworld import opengl

    from entl.envs import textures

    textures.install(opengl)  # seconds per texture file otherwise, in every process
    return miniworld


def gl_error(exc: BaseException) -> EntlError:
    """Wrap an error raised while creating a GL context into the user-facing message."""
    return EntlError(_MISSING_GL_HINT.format(detail=f"{type(exc).__name__}: {exc}"))
