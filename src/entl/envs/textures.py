"""MiniWorld's textures, decoded with Pillow instead of pyglet's pure-Python pixel conversion.

MiniWorld loads each texture file through ``pyglet.image.load(...).get_data("RGBA", ...)``.
Its PNGs are mostly RGB, and pyglet 1.5 turns RGB into RGBA with a regular-expression
substitution per pixel: about 1.6 s per 512x512 file on one core, paid again in every process
that builds a world (every ``entl eval``, every collection worker, every test). Pillow does the
same decoding in milliseconds. The GL upload below is MiniWorld's own (``Texture.load``), fed
the same bytes (RGBA rows bottom-up, pyglet's positive pitch), so the rendered frames are
bit-identical; a test checks that against the original loader.
"""

from __future__ import annotations

import numpy as np


def rgba_rows_bottom_up(path) -> tuple[bytes, int, int]:
    """The file's pixels as RGBA bytes, last image row first (what OpenGL reads as row 0)."""
    from PIL import Image

    with Image.open(path) as im:
        rgba = np.asarray(im.convert("RGBA"))
    h, w = rgba.shape[:2]
    return np.ascontiguousarray(rgba[::-1]).tobytes(), w, h


def install(opengl) -> None:
    """Replace ``miniworld.opengl.Texture.load`` by a Pillow-decoding one (idempotent)."""
    texture = opengl.Texture
    if getattr(texture.load, "_entl_pillow", False):
        return
    import pyglet
    from pyglet import gl

    def load(cls, tex_path):
        data, w, h = rgba_rows_bottom_up(tex_path)
        img = pyglet.image.ImageData(w, h, "RGBA", data, pitch=w * 4)
        tex = img.get_texture()
        gl.glEnable(tex.target)
        gl.glBindTexture(tex.target, tex.id)
        gl.glTexImage2D(gl.GL_TEXTURE_2D, 0, gl.GL_RGB, w, h, 0, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, data)
        gl.glHint(gl.GL_GENERATE_MIPMAP_HINT, gl.GL_NICEST)
        gl.glGenerateMipmap(gl.GL_TEXTURE_2D)
        gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MAG_FILTER, gl.GL_LINEAR)
        gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MIN_FILTER, gl.GL_LINEAR_MIPMAP_LINEAR)
        gl.glBindTexture(gl.GL_TEXTURE_2D, 0)
        return tex

    load._entl_pillow = True
    texture.load = classmethod(load)


__all__ = ["install", "rgba_rows_bottom_up"]
